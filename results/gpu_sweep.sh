#!/usr/bin/env bash
# One share of the #6 sweep on the GPU machine, within the device tool's limits (10 min a command, at most
# 8 files of <= 16 MiB back):
#   bash results/gpu_sweep.sh STOP_S [balance.sweep options ...]
# runs `python -m balance.sweep out=results/repro runs=runs/sweep stop_after_s=STOP_S <options>` (it resumes
# whatever is on disk), then packs what the sweep needs to go on -- per run its config.yaml, metrics.csv, latest
# checkpoint and evaluation, plus results/repro -- into $OUT/sweep/sweep.tgz.NN (15 MB pieces) and the log.
# Here: `bash results/gpu_sweep.sh unpack <folder with the pieces>` restores runs/sweep and results/repro. A finished,
# evaluated run lives on in results/repro/records (tracked), so the next call needs `carry: ["runs/sweep"]` only
# for runs that are still unfinished.
set -o pipefail
if [ "$1" = unpack ]; then
  cat "$2"/sweep.tgz.* | tar xzf - && echo "unpacked: $(ls -d runs/sweep/*/* | wc -l) runs" && exit 0
  exit 1
fi
STOP=$1; shift
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 WARP_CACHE_PATH=/tmp/wc
D="$OUT/sweep"; mkdir -p "$D"
{ echo "# card: $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)"
  echo "# python -m balance.sweep out=results/repro runs=runs/sweep stop_after_s=$STOP $*"; } > "$D/sweep.log"
# A warm machine keeps runs/sweep between calls, but each call re-sends the working tree, results/repro (tracked)
# included: take back the copy an earlier share on this machine left, whose manifest and records are the newer.
if [ -d /tmp/sweep_repro ]; then
  rm -rf results/repro && cp -a /tmp/sweep_repro results/repro
  echo "# results/repro: taken from the previous share on this machine" >> "$D/sweep.log"
fi
# The package silences Warp's per-module lines (balance.logger.quiet), so count the cache's entries instead.
before=$(find /tmp/wc -mindepth 2 -maxdepth 2 -name "wp_*" 2>/dev/null | wc -l)
python -m balance.sweep out=results/repro runs=runs/sweep stop_after_s="$STOP" "$@" 2>&1 \
  | grep --line-buffered -v -e '^Module' -e linesearch -e 'To disable the print' >> "$D/sweep.log"
echo "# exit $?" >> "$D/sweep.log"
after=$(find /tmp/wc -mindepth 2 -maxdepth 2 -name "wp_*" 2>/dev/null | wc -l)
echo "# warp kernel cache (/tmp/wc/<warp version>/wp_*): $before entries before this share, $after after, $((after - before)) built by it" >> "$D/sweep.log"
rm -rf /tmp/sweep_repro && cp -a results/repro /tmp/sweep_repro
keep=(results/repro)
for r in runs/sweep/*/*/; do
  r=${r%/}; keep+=("$r/config.yaml" "$r/metrics.csv")
  last=$(ls -v "$r"/model_*.pt 2>/dev/null | tail -1); [ -n "$last" ] && keep+=("$last")
  [ -d "$r/sweep_eval" ] && keep+=("$r/sweep_eval")
done
tar czf - --ignore-failed-read "${keep[@]}" 2>/dev/null | split -b 15m -d - "$D/sweep.tgz."
ls -la "$D"; tail -5 "$D/sweep.log"
