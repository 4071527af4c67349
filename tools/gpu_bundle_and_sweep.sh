#!/usr/bin/env bash
# The GPU run behind the README's GPU numbers (one H100, via the device tool).
# Usage: bash tools/gpu_bundle_and_sweep.sh OUT_DIR HEADS GUIDANCE TRIALS [BUNDLE_S SWEEP_S BENCH_S]
#   trains the checkpoints (python -m mjx_cf.bundle --preset default --export), runs the sweep with
#   them on CF-Spatial and the in-domain LIBERO-Spatial tasks, then the env throughput benchmark.
set -uo pipefail
OUT=${1:?out dir}; HEADS=${2:-l1}; GUIDANCE=${3:-none,tf,va}; TRIALS=${4:-20}
T_BUNDLE=${5:-330}; T_SWEEP=${6:-150}; T_BENCH=${7:-90}
export PYTHONUNBUFFERED=1
WORK=/tmp/work
mkdir -p "$OUT" "$WORK"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
{ time timeout "$T_BUNDLE" python -m mjx_cf.bundle --work "$WORK" --preset default --set heads="$HEADS" --export ; } 2>&1 \
  | grep -v -i "warp\|it/s\]\|ep/s\]" | tee "$OUT/bundle.log"
tar -czf - mjx_cf/checkpoints | split -b 15M - "$OUT/checkpoints.tgz.part"  # a file over 16 MiB does not come back: cat checkpoints.tgz.part* | tar -xz
for h in ${HEADS//,/ }; do
  { time timeout "$T_SWEEP" python -m mjx_cf.sweep --suite libero_cf_spatial libero_spatial \
      --trials "$TRIALS" --omega 0:3:n4 --guidance ${GUIDANCE//,/ } --head "$h" \
      --out "$WORK/sweep_$h" --overwrite --chunk-size 8192 ; } 2>&1 \
      | grep -v -i "warp\|trial/s\]\|trial/s, " | tee "$OUT/sweep_$h.log"
done
tar -C "$WORK" -czf "$OUT/reports.tgz" $(cd "$WORK" && ls -d sweep_*/report.md sweep_*/results.json sweep_*/trials.csv sweep_*/tables sweep_*/figures 2>/dev/null)
timeout "$T_BENCH" python -m benchmarks.env_throughput --batches 256,1024,4096 --steps 20 --json "$OUT/env_throughput_gpu.json" 2>&1 | grep -v -i warp | tee "$OUT/bench.log"
ls -la "$OUT"
