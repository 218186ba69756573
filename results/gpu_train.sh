#!/usr/bin/env bash
# One training command on the GPU machine (device tool), resumable across commands:
#   bash results/gpu_train.sh RUN_DIR STOP_S [train.py overrides ...]
# Starts RUN_DIR with the overrides, or resumes it when RUN_DIR/config.yaml exists (the overrides are then
# ignored); stops after STOP_S s of wall time (stop_after_s, with a checkpoint). The log, metrics.csv,
# config.yaml and the last checkpoint go to $OUT/<run name>/ (what comes back from the machine).
set -o pipefail
RUN=$1; STOP=$2; shift 2
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
NAME=$(basename "$RUN"); mkdir -p "$OUT/$NAME"
if [ -f "$RUN/config.yaml" ]; then args=(resume="$RUN" stop_after_s="$STOP")
else args=(task=balance run_dir="$RUN" stop_after_s="$STOP" "$@"); fi
echo "python train.py ${args[*]}" | tee "$OUT/$NAME/command.txt"
python train.py "${args[@]}" 2>&1 | grep --line-buffered -v -e '^Module' -e linesearch -e 'To disable the print' \
  >> "$OUT/$NAME/train.log"
echo "exit $?" >> "$OUT/$NAME/train.log"
cp "$RUN/metrics.csv" "$RUN/config.yaml" "$OUT/$NAME/" 2>/dev/null
last=$(ls -v "$RUN"/model_*.pt 2>/dev/null | tail -1); [ -n "$last" ] && cp "$last" "$OUT/$NAME/"
nvidia-smi --query-gpu=name --format=csv,noheader > "$OUT/$NAME/gpu.txt"
tail -4 "$OUT/$NAME/train.log"
