#!/usr/bin/env bash
# The throughput benchmark (physics, env step and PPO end to end at several world counts, and the phase profile of
# one training iteration), written to an output folder with the card's name:
#
#   bash scripts/bench.sh OUT_DIR [python -m balance.bench options ...]
#
# OUT_DIR gets bench.json, bench.md (the table, one row per measurement, the card in every row) and bench.log.
# Without options it runs the README's table: worlds 1024-16384, the env step and PPO at 3 substeps.
set -o pipefail
[ $# -ge 1 ] || { echo "usage: bash scripts/bench.sh OUT_DIR [python -m balance.bench options ...]" >&2; exit 2; }
DEST=$(realpath -m "$1"); shift
PY=${PYTHON:-python3}
cd "$(dirname "$0")/.."   # the repository (train.py, play.py); the paths given were made absolute first
mkdir -p "$DEST"
[ $# -gt 0 ] || set -- worlds=[1024,4096,8192,16384] env=true ppo=3 profile=4096 steps=100 warmup=10
{ echo "# card: $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null || echo CPU)"
  echo "# $PY -m balance.bench $* json=$DEST/bench.json md=$DEST/bench.md"; } > "$DEST/bench.log"
$PY -m balance.bench "$@" json="$DEST/bench.json" md="$DEST/bench.md" 2>&1 | tee -a "$DEST/bench.log"
