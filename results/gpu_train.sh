#!/usr/bin/env bash
# One training command on the GPU machine (device tool), resumable across commands:
#   bash results/gpu_train.sh RUN_DIR STOP_S [train.py overrides ...]
# Starts RUN_DIR with the overrides, or resumes it when RUN_DIR/config.yaml exists (the overrides are then
# ignored); stops after STOP_S s of wall time (stop_after_s, with a checkpoint). Four files come back in
# $OUT/<run name>/: train.log (card, command, console; its first line gives the set-up time, Warp's kernel
# compilation included), metrics.csv, config.yaml and the last checkpoint (the device tool returns <= 8 files).
set -o pipefail
RUN=$1; STOP=$2; shift 2
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
NAME=$(basename "$RUN"); D="$OUT/$NAME"; mkdir -p "$D"
if [ -f "$RUN/config.yaml" ]; then args=(resume="$RUN" stop_after_s="$STOP")
else args=(task=balance run_dir="$RUN" stop_after_s="$STOP" "$@"); fi
{ echo "# card: $(nvidia-smi --query-gpu=name --format=csv,noheader)"; echo "# python train.py ${args[*]}"
  echo "# warp cache: $(ls /tmp/wc 2>/dev/null | wc -l) entries before the run"; } > "$D/train.log"
python train.py "${args[@]}" 2>&1 \
  | grep --line-buffered -v -e '^Module' -e linesearch -e 'To disable the print' >> "$D/train.log"
echo "# exit $?" >> "$D/train.log"
cp "$RUN/metrics.csv" "$RUN/config.yaml" "$D/" 2>/dev/null
last=$(ls -v "$RUN"/model_*.pt 2>/dev/null | tail -1); [ -n "$last" ] && cp "$last" "$D/"
tail -3 "$D/train.log"
