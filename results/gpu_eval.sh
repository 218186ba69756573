#!/usr/bin/env bash
# play.py's evaluation of a run's last checkpoint on the GPU machine (2048 validation + 2048 tolerance
# episodes, ONNX export), written to $OUT/eval_<run name>/ (eval.json, table_vi.md, exported/, play.log):
#   bash results/gpu_eval.sh RUN_DIR [play.py options ...]
set -o pipefail
RUN=$1; shift
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
D="$OUT/eval_$(basename "$RUN")"; mkdir -p "$D"
echo "python play.py $RUN export=true out_dir=$D $*" > "$D/command.txt"
python play.py "$RUN" export=true out_dir="$D" "$@" 2>&1 | grep -v -e '^Module' | tee "$D/play.log" | tail -8
