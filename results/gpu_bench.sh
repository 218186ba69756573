#!/usr/bin/env bash
# #5's throughput table on the GPU machine: physics-only, env step and end-to-end PPO (train.py's default update
# plus rsl-rl's own) at 1024-16384 worlds, one bench run per substep count so that a command cut short keeps
# the rows already done; the phase profile of one iteration at 4096 worlds:
#   bash results/gpu_bench.sh [substeps ...]      (default: 3 4) -> $OUT/bench_s<N>.{json,md,log}
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
[ $# -gt 0 ] || set -- 3 4
for n in "$@"; do
  python -m balance.bench worlds=[1024,4096,8192,16384] substeps="[$n]" env=true ppo=3 ppo_update=[rsl_rl] \
    profile=4096 steps=100 warmup=10 json="$OUT/bench_s$n.json" md="$OUT/bench_s$n.md" 2>&1 \
    | grep --line-buffered -v -e '^Module' -e linesearch | tee "$OUT/bench_s$n.log" | grep '^|'
done
