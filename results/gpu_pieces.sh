#!/usr/bin/env bash
# Re-pack the staged wheels (.gpuwheels/p1..p4 from ../shared/gpu/stage_wheels.py) into five calls that each stay
# under the device tool's 64 MiB per call with today's working tree (~10 MiB) and a Warp cache piece beside them:
#   bash results/gpu_pieces.sh        # hard links in .gpuwheels/q1..q5, then prints each call's carry + command
set -e
W=.gpuwheels
[ -d $W/p1 ] && [ -d $W/p4 ] || { echo "error: no $W/p1..p4; run python3 ../shared/gpu/stage_wheels.py first" >&2; exit 2; }
rm -rf $W/q1 $W/q2 $W/q3 $W/q4 $W/q5 && mkdir -p $W/q1 $W/q2 $W/q3 $W/q4 $W/q5
ln $W/p1/*.part00 $W/q1/ && ln $W/p2/*.part01 $W/q2/ && ln $W/p3/*.part02 $W/q3/
ln $W/p4/mujoco-* $W/p1/*.whl $W/p3/newton-*.whl $W/q4/
ln $W/p4/usd_core-* $W/p4/install.sh $W/q5/
tree=$(git ls-files -z | xargs -0 du -cb | tail -1 | cut -f1)
untracked=$(git ls-files -z --others --exclude-standard | xargs -0 -r du -cb | tail -1 | cut -f1)
wc=(); for f in $W/wc/wc.tgz.*; do [ -e "$f" ] && wc+=("$f"); done
extra=([1]="" [2]="" [3]="" [4]="${wc[0]:-}" [5]="${wc[*]:1}")
for k in 1 2 3 4 5; do
  size=$(( tree + ${untracked:-0} + $(du -cb $W/q$k/* ${extra[$k]} | tail -1 | cut -f1) ))
  carry="\"$W/q$k\""; for f in ${extra[$k]}; do carry+=", \"$f\""; done
  cmd="mkdir -p /tmp/gpuwheels && cp $W/q$k/* /tmp/gpuwheels/"
  [ -n "${extra[$k]}" ] && cmd+=" && bash results/gpu_cache.sh restore"
  [ $k = 5 ] && cmd+=" && bash /tmp/gpuwheels/install.sh > /tmp/install.log 2>&1; tail -1 /tmp/install.log; <first command>"
  printf 'call %d (%.1f MiB of 64): carry [%s]\n  %s\n' $k "$(echo "$size / 1048576" | bc -l)" "$carry" "$cmd"
  [ $size -lt 67108864 ] || echo "  error: call $k is over 64 MiB" >&2
done
