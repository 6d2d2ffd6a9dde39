#!/usr/bin/env bash
#SBATCH --job-name=offbpg-compare
#SBATCH --requeue
#SBATCH --signal=B:TERM@120
#SBATCH --open-mode=append
#
# A sharded `offbpg compare` on Slurm: a job array with one task per shard, and a merge job
# that starts when every task has succeeded (--dependency=afterok).
#
# Submit (from a login node; prints the job ids):
#   scripts/slurm/compare.sbatch [--wait] [--sbatch "EXTRA SBATCH FLAGS"] SHARDS OUT -- COMPARE-FLAGS...
# e.g.
#   scripts/slurm/compare.sbatch --sbatch "--time=02:00:00 --cpus-per-task=2" 20 sweeps/reacher -- \
#       --env reacher --methods off-bpg,bpg --seeds 20
#
# Array task K runs `offbpg compare COMPARE-FLAGS --shard K/SHARDS --out OUT/part-K
# --threads $SLURM_CPUS_PER_TASK` (with --resume when OUT/part-K already exists); the merge job
# runs `offbpg compare merge OUT/part-0 ... OUT/part-(SHARDS-1) --out OUT/merged`. Logs go to
# OUT/logs/. --wait returns when the merge job has ended, with its exit status.
#
# Time limits and preemption: --signal=B:TERM@120 has Slurm send SIGTERM to this script 120 s
# before the time limit; it forwards the signal to offbpg, which checkpoints the runs in
# flight at the next episode boundary (finished runs are already saved), and then requeues the
# task (`scontrol requeue`, allowed by --requeue). The requeued task finds OUT/part-K and
# resumes it: finished runs are read back, checkpointed runs continue bit-identically. A task
# killed without warning (node failure) is requeued by Slurm and reruns only its unfinished
# runs from their start (every run is deterministic, so the result is the same).
#
# The offbpg binary: $OFFBPG, else `offbpg` on PATH, else target/release/offbpg of this
# repository (resolved at submission; the jobs get it as $OFFBPG).
set -euo pipefail

die() {
  echo "compare.sbatch: $*" >&2
  exit 2
}

case "${1:-}" in
__shard)
  # inside an array task: __shard SHARDS OUT -- COMPARE-FLAGS...
  shards=$2 out=$3
  shift 3
  [ "${1:-}" = "--" ] && shift
  k=${SLURM_ARRAY_TASK_ID:?not inside a Slurm array task}
  part="$out/part-$k"
  resume=()
  [ -f "$part/config.json" ] && resume=(--resume)
  echo "shard $k/$shards on $(hostname), job ${SLURM_JOB_ID:-?}, restart ${SLURM_RESTART_COUNT:-0}: $part ${resume[*]}"
  requeue=0
  "$OFFBPG" --quiet compare "$@" --shard "$k/$shards" --out "$part" \
    --threads "${SLURM_CPUS_PER_TASK:-1}" "${resume[@]}" &
  child=$!
  on_term() {
    echo "SIGTERM: offbpg checkpoints, then this task is requeued"
    requeue=1
    kill -TERM "$child" 2>/dev/null || true
  }
  trap on_term TERM
  rc=0
  wait "$child" || rc=$?
  # a trapped signal interrupts `wait`; wait again for offbpg's own exit status
  while kill -0 "$child" 2>/dev/null; do
    rc=0
    wait "$child" || rc=$?
  done
  if [ "$requeue" = 1 ] && [ "$rc" = 143 ]; then
    scontrol requeue "$SLURM_JOB_ID"
    exit 0
  fi
  exit "$rc"
  ;;
__merge)
  # inside the merge job: __merge SHARDS OUT
  shards=$2 out=$3
  parts=()
  for ((k = 0; k < shards; k++)); do parts+=("$out/part-$k"); done
  exec "$OFFBPG" --quiet compare merge "${parts[@]}" --out "$out/merged" --force
  ;;
esac

# submission
wait_flag=()
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
  --wait) wait_flag=(--wait); shift ;;
  --sbatch) read -r -a extra <<<"$2"; shift 2 ;;
  -h | --help) sed -n '2,/^set -euo/p' "$0" | sed '$d'; exit 0 ;;
  *) break ;;
  esac
done
[ $# -ge 3 ] || die "usage: $0 [--wait] [--sbatch FLAGS] SHARDS OUT -- COMPARE-FLAGS..."
shards=$1 out=$2
shift 2
[ "$1" = "--" ] || die "expected -- before the compare flags, got '$1'"
shift
[[ "$shards" =~ ^[1-9][0-9]*$ ]] || die "SHARDS must be a whole number ≥ 1, got '$shards'"
for a in "$@"; do
  case "$a" in
  --out | --out=* | --shard | --shard=* | --resume | --threads | --threads=*)
    die "do not pass $a in COMPARE-FLAGS (the script sets it per shard)" ;;
  esac
done
command -v sbatch >/dev/null || die "sbatch not found (is this a Slurm login node?)"
here=$(cd "$(dirname "$0")" && pwd)
if [ -z "${OFFBPG:-}" ]; then
  OFFBPG=$(command -v offbpg || true)
  [ -n "$OFFBPG" ] || OFFBPG="$here/../../target/release/offbpg"
fi
[ -x "$OFFBPG" ] || die "offbpg binary not found at '$OFFBPG' (build with cargo build --release or set OFFBPG)"
OFFBPG=$(cd "$(dirname "$OFFBPG")" && pwd)/$(basename "$OFFBPG")
mkdir -p "$out/logs"
out=$(cd "$out" && pwd)
export OFFBPG
array=$(sbatch --parsable --export=ALL --array="0-$((shards - 1))" \
  --output="$out/logs/shard-%a.out" "${extra[@]}" "$0" __shard "$shards" "$out" -- "$@")
array=${array%%;*}
echo "submitted array job $array ($shards shards) -> $out/part-*"
merge_opts=(--parsable --export=ALL --dependency="afterok:$array" --kill-on-invalid-dep=yes
  --job-name=offbpg-compare-merge --output="$out/logs/merge.out" --no-requeue)
if [ ${#wait_flag[@]} -gt 0 ]; then
  echo "merge job waits for $array; waiting for it to end"
  sbatch "${merge_opts[@]}" --wait "${extra[@]}" "$0" __merge "$shards" "$out"
  echo "merged into $out/merged"
else
  merge=$(sbatch "${merge_opts[@]}" "${extra[@]}" "$0" __merge "$shards" "$out")
  echo "submitted merge job ${merge%%;*} (after $array) -> $out/merged"
fi
