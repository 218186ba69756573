#!/usr/bin/env bash
# Where the time of one control step goes and what the speed knobs buy, at 4096 worlds, on the GPU machine:
# physics / env / PPO at 4 and 3 substeps (train.py's default update = CUDA graph, plus rsl-rl's and the sync-free
# one) + the physics kernel profile, then the env's scene with the cylinder roller, without multi-point CCD and
# with fewer solver iterations (all with env=true: the physics rows of bench's held scene are not comparable).
# Tables to $OUT/speed_*.md / .json (8 files: the device tool's limit).
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
B="python -m balance.bench worlds=[4096] steps=100 warmup=10"
# the CUDA-graph PPO update against the eager one (tests/test_fast_ppo.py; skipped on CPU-only machines)
python -m pytest -q -p no:cacheprovider tests/test_fast_ppo.py -k cuda 2>&1 | tail -3
$B substeps=[4,3] env=true ppo=3 ppo_update=[rsl_rl,sync_free] kernels=20 json=$OUT/speed_main.json \
  md=$OUT/speed_main.md 2>&1 | grep -v '^Module' | tee $OUT/speed_main.log
# the true cylinder roller in the env's scene (comparable with speed_main's physics and env rows)
$B substeps=[4] env=true scene.roller_shape=cylinder json=$OUT/speed_cylinder.json 2>&1 | grep '^|'
$B substeps=[4] env=true scene.multiccd=false json=$OUT/speed_noccd.json 2>&1 | grep '^|'
$B substeps=[4] env=true scene.iterations=10 scene.ls_iterations=5 json=$OUT/speed_iter.json 2>&1 | grep '^|'
