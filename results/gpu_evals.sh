#!/usr/bin/env bash
# play.py's evaluation (2048 validation + 2048 tolerance episodes, ONNX export) of several checkpoints of one run
# on the GPU machine, each packed as $OUT/eval_<run name>_<iteration>.tgz (the device tool returns <= 8 files):
#   bash results/gpu_evals.sh RUN_DIR ITERATION... [last] [-- play.py options ...]
# `last` names the run's latest checkpoint. Here: `tar xzf <file>` gives eval_<run name>_<iteration>/.
set -o pipefail
RUN=$1; shift
its=(); while [ $# -gt 0 ] && [ "$1" != "--" ]; do its+=("$1"); shift; done; [ "$1" = "--" ] && shift
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
for it in "${its[@]}"; do
  [ "$it" = last ] && it=$(ls -v "$RUN"/model_*.pt | tail -1 | sed 's/.*model_//; s/\.pt$//')
  [ -f "$RUN/model_$it.pt" ] || { echo "no $RUN/model_$it.pt"; continue; }
  N="eval_$(basename "$RUN")_$it"; D="$OUT/$N"; mkdir -p "$D"
  echo "python play.py $RUN/model_$it.pt export=true out_dir=$D $*" > "$D/command.txt"
  echo "# card: $(nvidia-smi --query-gpu=name --format=csv,noheader)" >> "$D/command.txt"
  python play.py "$RUN/model_$it.pt" export=true out_dir="$D" "$@" 2>&1 | grep -v -e '^Module' > "$D/play.log"
  echo "== iteration $it"; tail -4 "$D/play.log"
  tar czf "$D.tgz" -C "$OUT" "$N" && rm -r "$D"
done
