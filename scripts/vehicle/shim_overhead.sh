#!/usr/bin/env bash
# What the MAVLink shim adds to a lockstep JSBSim vehicle's own time per tick
# (docs/mavlink.md, "Measured"): one vehicle as agent 2 of a launched swarm, TICKS
# lockstep ticks; prints the vehicle's time per tick (flying and reporting, its own
# clock), the shim's (setpoint sent to the tick's last report received) and the
# difference. Usage: scripts/vehicle/shim_overhead.sh [SWARMLOC] [TICKS]
# (SWARMLOC built with --features mavlink; default target/release/swarmloc, 200 ticks;
# the vehicle runs with target/pyshim-venv/bin/python).
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${1:-target/release/swarmloc}
ticks=${2:-200}
py=${PYTHON:-target/pyshim-venv/bin/python}
sc=common/scenarios/jsbsim-c172.toml
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$dir"' EXIT
run_id="overhead-$$"
port=$("$py" -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
common=(--scenario "$sc" --ticks "$ticks" --particles 300 --run-id "$run_id")
"$bin" launch "${common[@]}" --external-agent 2 --out "$dir/run" --join-timeout-s 60 >"$dir/launch.out" 2>"$dir/launch.err" &
launcher=$!
sleep 1
"$py" scripts/vehicle/jsbsim_vehicle.py --scenario "$sc" --agent 2 --clock lockstep \
    --mavlink "udpout:127.0.0.1:$port" --exit-after-s 600 2>"$dir/vehicle.err" &
vehicle=$!
"$bin" agent --id 2 --shim mavlink --mavlink "udpin:127.0.0.1:$port" --mavlink-lockstep "${common[@]}" 2>"$dir/shim.err"
wait "$launcher"
kill -TERM "$vehicle"
wait "$vehicle" || true
v=$(sed -n 's/.*lockstep ticks, \([0-9.]*\) ms each.*/\1/p' "$dir/vehicle.err")
r=$(sed -n 's/.*reading each step.s setpoint \([0-9.]*\) ms.*/\1/p' "$dir/vehicle.err")
s=$(sed -n 's/.*ticks, \([0-9.]*\) ms each from the setpoint.*/\1/p' "$dir/shim.err")
h=$(sed -n 's/.*(\([0-9.]*\) ms of it from the reader thread.*/\1/p' "$dir/shim.err")
echo "vehicle: $v ms/tick flying and reporting; shim: $s ms/tick setpoint to last report; added by the shim and the link: $(echo "$s - $v" | bc -l) ms/tick, of which the vehicle reading the setpoint (pymavlink) $r ms and the shim's hand-off of the last report from its reader thread $h ms ($ticks ticks, load $(cut -d' ' -f1-3 /proc/loadavg))"
