#!/usr/bin/env bash
# Four PLS-R variants trained side by side on one GPU (4 processes x 4096 envs, time-sliced), each for
# STOP seconds of wall time; logs and a tarball of the run dirs (metrics + last checkpoint) go to DEST.
# Usage (from the repository root, on a GPU machine): bash results/pls_r/variants.sh DEST [STOP]
DEST=$(realpath -m "${1:?usage: bash results/pls_r/variants.sh DEST [STOP]}"); STOP=${2:-330}
mkdir -p "$DEST"; export PYTHONUNBUFFERED=1
run() {
  local name=$1; shift
  python train.py task=balance mode=PLS-R num_envs=4096 max_iterations=1145 run_dir=runs/PLS-R/$name \
    stop_after_s=$STOP save_interval=50 "$@" 2>&1 \
    | grep --line-buffered -v -e '^Module' -e linesearch -e 'To disable the print' > "$DEST/$name.log"
}
# reward=paper was the default when these ran (2026-12-12); it is spelled out so the script reproduces them
run heavy_roller reward=paper scene.roller_inertia_scale=12 &
sleep 60  # the first process compiles the kernels into the shared cache
run init_std_05 reward=paper init_std=0.5 &
run reference scene.roller_inertia_scale=12 reward=reference &
run elliptic reward=paper scene.cone=elliptic &
wait
for d in runs/PLS-R/*/; do
  n=$(basename $d); mkdir -p /tmp/keep/$n
  cp $d/metrics.csv $d/config.yaml /tmp/keep/$n/; cp $(ls -v $d/model_*.pt | tail -1) /tmp/keep/$n/
done
tar czf "$DEST/variants.tgz" -C /tmp/keep .
nvidia-smi --query-gpu=name --format=csv,noheader
