#!/usr/bin/env bash
# Where the time of one control step goes and what the speed knobs buy, at 4096 worlds, on the GPU machine:
# physics / env / PPO (eager and torch.compile) at 4 and 3 substeps + the physics kernel profile, then physics
# only without multi-point CCD, with the capsule roller (+ its kernel profile) and with fewer solver iterations.
# Tables to $OUT/speed_*.md / .json (8 files: the device tool's limit).
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
B="python -m balance.bench --worlds 4096 --steps 100 --warmup 10"
# the CUDA-graph PPO update against the eager one (tests/test_fast_ppo.py; skipped on CPU-only machines)
python -m pytest -q -p no:cacheprovider tests/test_fast_ppo.py -k cuda 2>&1 | tail -3
$B --substeps 4 3 --env --ppo 3 --ppo-compile default --ppo-update sync_free graph --kernels 20 --json $OUT/speed_main.json \
  --md $OUT/speed_main.md 2>&1 | grep -v '^Module' | tee $OUT/speed_main.log
$B --substeps 4 --scene multiccd=false --json $OUT/speed_noccd.json 2>&1 | grep '^|'
$B --substeps 4 --scene roller_shape=capsule --kernels 20 --json $OUT/speed_capsule.json \
  2>&1 | grep '^|'
$B --substeps 4 --scene iterations=10 ls_iterations=5 --json $OUT/speed_iter.json 2>&1 \
  | grep '^|'
