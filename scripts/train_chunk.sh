#!/usr/bin/env bash
# Train one run within a job's time limit, resuming where the last job stopped: for schedulers (Slurm, PBS, ...)
# that kill jobs after a fixed wall time. Each call trains until STOP_S seconds have passed (train.py's
# stop_after_s: the set-up is counted), saves a checkpoint and exits 0; call it again (resubmit the job) until it
# prints "finished".
#
#   bash scripts/train_chunk.sh RUN_DIR STOP_S [train.py overrides ...]
#
# RUN_DIR is the run's output folder: a new run is started there with the overrides (e.g. mode=PLS-RP seed=1);
# once RUN_DIR/config.yaml exists the run is resumed from its latest checkpoint and the overrides are ignored (the
# run keeps its recorded config). The console goes to RUN_DIR/train_chunks.log as well.
# Example (Slurm, 4 h jobs):  sbatch --time=04:00:00 --wrap "bash scripts/train_chunk.sh runs/plsrp_s1 14100 mode=PLS-RP seed=1"
set -o pipefail
[ $# -ge 2 ] || { echo "usage: bash scripts/train_chunk.sh RUN_DIR STOP_S [train.py overrides ...]" >&2; exit 2; }
RUN=$(realpath -m "$1"); STOP=$2; shift 2
PY=${PYTHON:-python3}
cd "$(dirname "$0")/.."   # the repository (train.py, play.py); the paths given were made absolute first
mkdir -p "$RUN"
if [ -f "$RUN/config.yaml" ]; then args=(resume="$RUN" stop_after_s="$STOP")
else args=(run_dir="$RUN" stop_after_s="$STOP" "$@"); fi
echo "# $(date -u +%FT%TZ) $PY train.py ${args[*]}" >> "$RUN/train_chunks.log"
$PY train.py "${args[@]}" 2>&1 | tee -a "$RUN/train_chunks.log"
rc=$?
[ $rc -eq 0 ] || exit $rc
target=$($PY -c "import sys, yaml; print(yaml.safe_load(open(sys.argv[1]))['max_iterations'])" "$RUN/config.yaml")
last=$(ls "$RUN" | sed -n 's/^model_\([0-9]*\)\.pt$/\1/p' | sort -n | tail -1)
if [ -n "$last" ] && [ $((last + 1)) -ge "$target" ]; then echo "finished: $RUN/model_$last.pt"
else echo "not finished: iteration ${last:-none} of $target; run this command again"; fi
