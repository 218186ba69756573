#!/usr/bin/env bash
# Build the CUDA kernels on a host without a GPU, for a GPU node that should not spend its first minutes compiling
# them (an offline node, a short job):
#
#   bash scripts/build_cuda_kernels.sh OUT_DIR [ARCH ...]       # ARCH: 90 (H100, H200; the default), 80, 89, ...
#
# OUT_DIR becomes a Warp kernel cache (OUT_DIR/<warp version>/...) and build.log; on the GPU node, with this
# checkout and the same pinned packages, `WARP_CACHE_PATH=OUT_DIR python train.py ...` loads the kernels from it.
# Copy the folder there (it is a few tens of MiB). See `python -m balance.precompile --help`.
set -o pipefail
[ $# -ge 1 ] || { echo "usage: bash scripts/build_cuda_kernels.sh OUT_DIR [ARCH ...]" >&2; exit 2; }
DEST=$(realpath -m "$1"); shift
ARCH=$(IFS=,; echo "[${*:-90}]")
PY=${PYTHON:-python3}
cd "$(dirname "$0")/.."   # the repository whose kernels are built; the path given was made absolute first
mkdir -p "$DEST"
echo "# $PY -m balance.precompile out=$DEST arch=$ARCH" > "$DEST/build.log"
$PY -m balance.precompile out="$DEST" arch="$ARCH" 2>&1 | tee -a "$DEST/build.log"
