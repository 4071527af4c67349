#!/usr/bin/env bash
# The GPU run behind the bundled checkpoints and the README's numbers (one H100, via the device tool).
# Usage: bash tools/gpu_bundle_and_sweep.sh OUT_DIR HEADS GUIDANCE TRIALS
#   trains the bundled checkpoints (python -m mjx_cf.bundle --preset default --export), then runs
#   the sweep with them on CF-Spatial, CF-Focused and the in-domain LIBERO-Spatial tasks.
set -uo pipefail
OUT=${1:?out dir}; HEADS=${2:-l1}; GUIDANCE=${3:-none,tf,va}; TRIALS=${4:-20}
export PYTHONUNBUFFERED=1
WORK=/tmp/work
mkdir -p "$OUT" "$WORK"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
{ time python -m mjx_cf.bundle --work "$WORK" --preset default --set heads="$HEADS" --export ; } 2>&1 \
  | grep -v -i "warp\|it/s\]\|ep/s\]" | tee "$OUT/bundle.log"
for h in ${HEADS//,/ }; do
  { time python -m mjx_cf.sweep --suite libero_cf_spatial libero_cf_spatial_focused libero_spatial \
      --trials "$TRIALS" --omega 0:3:n4 --guidance ${GUIDANCE//,/ } --head "$h" \
      --out "$WORK/sweep_$h" --overwrite --chunk-size 8192 ; } 2>&1 \
      | grep -v -i "warp\|trial/s\]\|trial/s, " | tee "$OUT/sweep_$h.log"
done
tar -czf "$OUT/checkpoints.tgz" mjx_cf/checkpoints
tar -C "$WORK" -czf "$OUT/reports.tgz" $(cd "$WORK" && ls -d sweep_*/report.md sweep_*/results.json sweep_*/trials.csv sweep_*/tables sweep_*/figures 2>/dev/null)
ls -la "$OUT"
