#!/usr/bin/env bash
# The GPU machine's Warp kernel cache (/tmp/wc), so that a fresh machine need not compile every kernel again
# (~4 min before the first training iteration on an empty cache, 2026-12-12; 44 MB, 17.6 MB gzipped):
#   bash results/gpu_cache.sh save     # on a machine that compiled everything: $OUT/wcache/wc.tgz.NN-of-MM
#                                      # of /tmp/wc (of $WC_ROOT/wc if set: results/gpu_precompile.py),
#                                      # 6 MiB pieces, small enough to ride along with the wheel pieces p2..p4
#   bash results/gpu_cache.sh restore  # in each call that carries pieces (.gpuwheels/wc/wc.tgz.*): keeps them in
#                                      # /tmp/wcparts and unpacks into /tmp/wc once all MM of them are there
# Here, between the two: copy the returned pieces into the ignored .gpuwheels/wc/ and carry one or two of them in
# each wheel call, e.g. carry [".gpuwheels/p2", ".gpuwheels/wc/wc.tgz.00-of-03"].
set -e
case "$1" in
  save)
    mkdir -p "$OUT/wcache" && tar czf - -C "${WC_ROOT:-/tmp}" wc | split -b 6m -d - "$OUT/wcache/wc.tgz."
    n=$(ls "$OUT"/wcache/wc.tgz.* | wc -l)
    for f in "$OUT"/wcache/wc.tgz.*; do mv "$f" "$f-of-$(printf %02d "$n")"; done
    ls -la "$OUT/wcache" ;;
  restore)
    mkdir -p /tmp/wcparts && cp .gpuwheels/wc/wc.tgz.* /tmp/wcparts/ 2>/dev/null || true
    have=$(ls /tmp/wcparts | wc -l); first=$(ls /tmp/wcparts | head -1)
    if [ "$have" -eq 0 ]; then echo "warp cache: no pieces carried"; exit 0; fi
    want=$((10#${first##*-of-}))
    if [ "$have" -lt "$want" ]; then echo "warp cache: $have of $want pieces so far"; exit 0; fi
    cat /tmp/wcparts/wc.tgz.* | tar xzf - -C /tmp && echo "warp cache: restored, $(ls /tmp/wc | wc -l) entries" ;;
  *) echo "usage: bash results/gpu_cache.sh save|restore" >&2; exit 2 ;;
esac
