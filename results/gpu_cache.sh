#!/usr/bin/env bash
# The GPU machine's Warp kernel cache (/tmp/wc), so that a fresh machine need not compile every kernel again
# (~4 min before the first training iteration on an empty cache, 2026-12-12):
#   bash results/gpu_cache.sh save      # on the GPU machine: $OUT/wcache/wc.tgz.00, .01, ... (15 MB pieces)
#   bash results/gpu_cache.sh restore   # on the GPU machine: unpack .gpuwheels/wc/wc.tgz.* into /tmp/wc
# Here, between the two: copy the returned pieces to .gpuwheels/wc/ (ignored) and carry that folder in one call.
case "$1" in
  save) mkdir -p "$OUT/wcache" && tar czf - -C /tmp wc | split -b 15m -d - "$OUT/wcache/wc.tgz." \
          && ls -la "$OUT/wcache" ;;
  restore) cat .gpuwheels/wc/wc.tgz.* | tar xzf - -C /tmp && echo "warp cache: $(ls /tmp/wc | wc -l) entries" ;;
  *) echo "usage: bash results/gpu_cache.sh save|restore" >&2; exit 2 ;;
esac
