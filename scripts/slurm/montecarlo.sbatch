#!/bin/bash
# A swarmloc Monte Carlo study on a Slurm cluster: a job array of shards, then a merge
# job that runs once every shard has succeeded.
#
#   jid=$(sbatch --parsable --array=0-$((N - 1)) scripts/slurm/montecarlo.sbatch shard OUT N TRIALS [OPTION...])
#   sbatch --dependency=afterok:$jid scripts/slurm/montecarlo.sbatch merge OUT N
#
# shard: array task I runs `swarmloc montecarlo --shard I/N --trials TRIALS --out OUT/shard-I`
#        with the montecarlo OPTIONs (--noise, --methods, --particles, --ticks, --seed,
#        --scenario …; give every shard the same ones) and one worker per allocated CPU
#        (sbatch -c K for K). A requeued task finds its shard finished and exits, or
#        resumes it.
# merge: `swarmloc montecarlo merge OUT/merged OUT/shard-0 … OUT/shard-(N-1)`: the files an
#        unsharded study writes (refused, exit 2, if a shard is missing or foreign).
#
# The binary is $SWARMLOC (default: `swarmloc` on the PATH); sbatch passes the
# submitting shell's environment on by default.
#SBATCH --job-name=swarmloc-montecarlo
#SBATCH --output=slurm-%x-%j.out
set -euo pipefail

usage() {
    echo "usage: montecarlo.sbatch shard OUT N TRIALS [OPTION...] | merge OUT N" >&2
    exit 2
}
[ $# -ge 3 ] || usage
mode=$1 out=$2 n=$3
shift 3
case $n in '' | *[!0-9]*) usage ;; esac
bin=${SWARMLOC:-swarmloc}

case $mode in
shard)
    [ $# -ge 1 ] || usage
    trials=$1
    shift
    : "${SLURM_ARRAY_TASK_ID:?shard mode runs as a job array task (sbatch --array=0-$((n - 1)))}"
    count=${SLURM_ARRAY_TASK_COUNT:-$n}
    if [ "$count" != "$n" ]; then
        echo "montecarlo.sbatch: the array has $count tasks but N is $n" >&2
        exit 2
    fi
    exec "$bin" montecarlo --shard "$SLURM_ARRAY_TASK_ID/$n" --trials "$trials" \
        --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "$out/shard-$SLURM_ARRAY_TASK_ID" "$@"
    ;;
merge)
    [ $# -eq 0 ] || usage
    dirs=()
    for ((i = 0; i < n; i++)); do dirs+=("$out/shard-$i"); done
    exec "$bin" montecarlo merge "$out/merged" "${dirs[@]}"
    ;;
*) usage ;;
esac
