#!/usr/bin/env bash
# Trains the bundled checkpoints on the GPU (one H100/H200 via the device tool) and packs them:
#   bash tools/gpu_bundle.sh OUT [TIMEOUT_S] [BUNDLE --set overrides...]
# writes OUT/bundle.log, OUT/checkpoints.tgz.part* (mjx_cf/checkpoints after --export) and
# OUT/manifests.tgz (the corpora's manifests: per-task expert episodes kept).
set -uo pipefail
OUT=${1:?out dir}; T=${2:-540}; shift 2 || true
export PYTHONUNBUFFERED=1
# work dir inside the checkout (an ignored path): a warm device keeps it between calls, so a
# call that ran out of time resumes from its cached demo groups and finished heads.
WORK=${WORK:-$PWD/runs/gpu_bundle}
mkdir -p "$OUT" "$WORK"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
{ time timeout "$T" python -m mjx_cf.bundle --work "$WORK" --preset default --jobs 4 --export --set "$@" ; } 2>&1 \
  | grep -v -i "warp\|it/s\]\|ep/s\]" | tee "$OUT/bundle.log"
tar -czf - mjx_cf/checkpoints | split -b 15M - "$OUT/checkpoints.tgz.part"  # a file over 16 MiB does not come back: cat checkpoints.tgz.part* | tar -xz
tar -C "$WORK" -czf "$OUT/manifests.tgz" $(cd "$WORK" && ls data/*/manifest.json runs/*/DONE 2>/dev/null)
ls -la "$OUT"
