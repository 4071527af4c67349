#!/usr/bin/env bash
# A LIBERO-CF sweep on the GPU (device tool) with the bundled checkpoints, packed for the trip back:
#   bash tools/gpu_sweep.sh OUT TIMEOUT_S [python -m mjx_cf.sweep arguments...]
# writes OUT/sweep.log and OUT/report.tgz (report.md, results.json, trials.csv, tables, figures).
set -uo pipefail
OUT=${1:?out dir}; T=${2:-500}; shift 2
export PYTHONUNBUFFERED=1
RUN=/tmp/sweep_run
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
{ time timeout "$T" python -m mjx_cf.sweep --out "$RUN" --overwrite "$@" ; } 2>&1 \
  | grep -v -i "warp\|trial/s\]\|trials_per_s" | tee "$OUT/sweep.log"
tar -C "$RUN" -czf "$OUT/report.tgz" $(cd "$RUN" && ls -d report.md results.json trials.csv run.json tables figures 2>/dev/null)
ls -la "$OUT"
