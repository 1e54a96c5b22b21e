#!/usr/bin/env bash
# Soak: one long launch, with the resident memory of every process of the swarm
# sampled once a second from /proc. Usage:
#   scripts/soak.sh [OUT_DIR] [launch options…]     (default: 20000 ticks, 4 agents)
# Writes OUT_DIR/rss.csv (seconds,rows,process,rss_kb,anon_kb) and prints, per process,
# VmRSS and RssAnon after warm-up (the first sample past 10 % of the ticks) and at the
# last sample. RssAnon (heap, stacks) is what a leak grows; VmRSS also counts the run's
# shared-memory pages as they are first touched, bounded by the services' sizes.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/soak-$(date -u +%Y%m%d-%H%M%S)}
shift || true
args=("$@")
[ ${#args[@]} -eq 0 ] && args=(--ticks 20000)
ticks=20000
for ((k = 0; k < ${#args[@]}; k++)); do
    [ "${args[$k]}" = --ticks ] && ticks=${args[$((k + 1))]}
done

cargo build --release --quiet
bin=target/release/swarmloc
"$bin" launch --out "$out" "${args[@]}" >"$out.stdout" 2>"$out.stderr" &
launcher=$!
start=$(date +%s.%N)
echo "seconds,rows,process,rss_kb,anon_kb" >"$out.rss.csv"
rss() { awk '/^VmRSS/ {r = $2} /^RssAnon/ {a = $2} END {if (r != "") print r "," a}' "/proc/$1/status" 2>/dev/null || true; }
while kill -0 "$launcher" 2>/dev/null; do
    sleep 1
    [ -f "$out/logs/pids.txt" ] || continue
    now=$(date +%s.%N)
    rows=$(($(wc -l <"$out/trace.csv" 2>/dev/null || echo 1) - 1))
    t=$(echo "$now - $start" | bc)
    r=$(rss "$launcher")
    [ -n "$r" ] && echo "$t,$rows,launcher,$r" >>"$out.rss.csv"
    while read -r pid name; do
        r=$(rss "$pid")
        [ -n "$r" ] && echo "$t,$rows,$name,$r" >>"$out.rss.csv"
    done <"$out/logs/pids.txt"
done
wait "$launcher" || { echo "soak: the launch failed (see $out.stderr)" >&2; exit 1; }
mv "$out.rss.csv" "$out/rss.csv"
mv "$out.stdout" "$out/launch.stdout"
mv "$out.stderr" "$out/launch.stderr"
awk -F, -v warm=$((ticks / 10)) 'NR > 1 && $2 >= warm {
        if (!($3 in first)) { first[$3] = $4; firsta[$3] = $5; firstrow[$3] = $2 }
        last[$3] = $4; lasta[$3] = $5; lastrow[$3] = $2
    }
    END {
        for (p in first) printf "%-12s %10d %10d %8d %10d %10d %8d   (rows %d -> %d)\n", p, first[p], last[p], last[p] - first[p], firsta[p], lasta[p], lasta[p] - firsta[p], firstrow[p], lastrow[p]
    }' "$out/rss.csv" | sort | { printf "%-12s %10s %10s %8s %10s %10s %8s\n" process "RSS warm" "RSS last" "growth" "anon warm" "anon last" "growth"; cat; }
echo "soak: $out"
