#!/bin/bash
# Issue 26, item 9: how long a restarted estimator takes at tick 10 000.
# Usage: scripts/recovery-at-10k.sh SWARMLOC_BINARY OUT_DIR
# Launches 10 400 ticks of the default scenario (asap), SIGKILLs the estimator once
# trace.csv has 10 000 rows, and prints the restarted estimator's rebuild line; the
# launcher's recovery time is `swarm.restarts[].recovery_ms` in OUT_DIR/summary.json.
set -u
BIN=$1; OUT=$2; rm -rf "$OUT"
"$BIN" launch --out "$OUT" --ticks 10400 --seed 3 >/dev/null 2>"$OUT.err" &
L=$!
while [ "$(wc -l < "$OUT/trace.csv" 2>/dev/null || echo 0)" -lt 10001 ]; do
    sleep 0.2
    if ! kill -0 $L 2>/dev/null; then echo "the launch ended early"; cat "$OUT.err"; exit 1; fi
done
P=$(grep " estimator$" "$OUT/logs/pids.txt" | tail -1 | cut -d' ' -f1)
kill -KILL "$P"
wait $L; echo "launch rc=$?"
grep -h "rebuilt the filter\|resumed from" "$OUT/logs/estimator.log"
python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['swarm']['restarts'])" "$OUT/summary.json"
