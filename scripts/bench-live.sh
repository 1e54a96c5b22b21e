#!/usr/bin/env bash
# BENCHMARKS.md, "Live view": the tick period of `launch` without `--foxglove` and with
# it and one reading client (Foxglove's npm client, tests/js/live_client.js), runs
# alternating. Needs a release build with `--features foxglove` and target/npm-live
# (`bash .ci/run` or the live test installs it). Extra arguments go to both launches.
#   N=5 scripts/bench-live.sh [--particles P ...]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/swarmloc}
N=${N:-5}
export NODE_PATH=$PWD/target/npm-live/node_modules
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
uptime
for i in $(seq 1 "$N"); do
    off=$("$BIN" launch --out "$tmp/off$i" "$@" | grep -o '[0-9.]* ms per tick')
    "$BIN" launch --foxglove 127.0.0.1:0 --out "$tmp/on$i" "$@" >"$tmp/on$i.out" 2>"$tmp/on$i.err" &
    pid=$!
    url=""
    for _ in $(seq 1 200); do
        url=$(grep -o 'ws://[0-9.:]*' "$tmp/on$i.err" || true)
        [ -n "$url" ] && break
        sleep 0.05
    done
    node tests/js/live_client.js "$url" "$tmp/got$i.jsonl" read >/dev/null &
    client=$!
    wait "$pid"
    wait "$client" || true
    on=$(grep -o '[0-9.]* ms per tick' "$tmp/on$i.out")
    msgs=$(wc -l <"$tmp/got$i.jsonl")
    served=$(grep -o '"ticks_served": [0-9]*' "$tmp/on$i/summary.json")
    echo "run $i: without $off, with one client $on ($msgs messages received, $served)"
done
uptime
