#!/bin/bash
# Issue 26, item 9: how long a restarted estimator takes at tick 10 000.
# Usage: scripts/recovery-at-10k.sh SWARMLOC_BINARY OUT_DIR
# Launches 12 000 ticks of the default scenario (asap), SIGKILLs the estimator once
# trace.csv has 10 000 rows, and prints the restarted estimator's rebuild line, the
# launcher's restart record (`swarm.restarts` in OUT_DIR/summary.json: `joined_ms` and
# `recovery_ms` count from the launcher noticing the exit) and `from_kill_ms`: from the
# SIGKILL to the first row past the tick it died after, as this script saw trace.csv
# grow (polled every millisecond).
set -u
BIN=$1; OUT=$2; rm -rf "$OUT"
"$BIN" launch --out "$OUT" --ticks 12000 --seed 3 >/dev/null 2>"$OUT.err" &
L=$!
while [ "$(wc -l < "$OUT/trace.csv" 2>/dev/null || echo 0)" -lt 10001 ]; do
    sleep 0.2
    if ! kill -0 $L 2>/dev/null; then echo "the launch ended early"; cat "$OUT.err"; exit 1; fi
done
P=$(grep " estimator$" "$OUT/logs/pids.txt" | tail -1 | cut -d' ' -f1)
# Kill, then note when each row appears (the rows a dead estimator's last estimates
# make come too; the restart record says which tick it died after).
python3 - "$P" "$OUT" <<'PY' > "$OUT.rows"
import os, sys, time
pid, out = int(sys.argv[1]), sys.argv[2]
f = open(os.path.join(out, "trace.csv"), "rb")
rows, seen = 0, []
def count():
    global rows
    rows += f.read().count(b"\n")
count()
t0 = time.monotonic()
os.kill(pid, 9)
while time.monotonic() - t0 < 3.0:
    before = rows
    count()
    if rows != before:
        seen.append((rows, time.monotonic() - t0))
    time.sleep(0.001)
for r, t in seen:
    print(r, t)
PY
wait $L; echo "launch rc=$?"
grep -h "rebuilt the filter\|resumed from" "$OUT/logs/estimator.log"
python3 - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
r = json.load(open(out + "/summary.json"))["swarm"].get("restarts", [])
if not r:
    print("no restart (the kill came after the run's end)"); sys.exit()
r = r[0]
# Row k of the file (header is row 1) is tick k - 2; the first row past after_tick.
want = r["after_tick"] + 3
rows = [l.split() for l in open(out + ".rows")]
t = next((float(s) * 1e3 for n, s in rows if int(n) >= want), None)
print(r, "from_kill_ms:", None if t is None else round(t, 1))
PY
