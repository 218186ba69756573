#!/usr/bin/env bash
# Evaluate a run's latest checkpoint (or a given checkpoint) as the paper does -- 2048 validation and 2048
# disturbance episodes per protocol (play.py's defaults) -- and export the policy, into an output folder:
#
#   bash scripts/evaluate.sh CHECKPOINT_OR_RUN_DIR OUT_DIR [play.py options ...]
#
# OUT_DIR gets eval.json, table_vi.md, exported/ and play.log (the console, with the card's name first).
set -o pipefail
[ $# -ge 2 ] || { echo "usage: bash scripts/evaluate.sh CHECKPOINT_OR_RUN_DIR OUT_DIR [play.py options ...]" >&2; exit 2; }
CKPT=$(realpath -m "$1"); DEST=$(realpath -m "$2"); shift 2
PY=${PYTHON:-python3}
cd "$(dirname "$0")/.."   # the repository (train.py, play.py); the paths given were made absolute first
mkdir -p "$DEST"
{ echo "# card: $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null || echo CPU)"
  echo "# $PY play.py $CKPT export=true out_dir=$DEST $*"; } > "$DEST/play.log"
$PY play.py "$CKPT" export=true out_dir="$DEST" "$@" 2>&1 | tee -a "$DEST/play.log"
