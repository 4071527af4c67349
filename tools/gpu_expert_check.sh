#!/usr/bin/env bash
# The scripted expert at 32 seeds per task on the GPU (issue 2: every task >= 90% over >= 32 seeds),
# then the env throughput row, in one device call (<= 600 s):
#   bash tools/gpu_expert_check.sh OUT [DEADLINE_S] [SUITE ...]   -> OUT/expert_check_32.txt, OUT/env_throughput.json
# The check prints each bucket as it finishes, so a call stopped by its timeout keeps the buckets done.
set -u
OUT=${1:?out}; DEADLINE=${2:-570}; shift 2 || shift $#
SUITES=${*:-libero_cf_spatial_focused libero_cf_ood libero_cf_long libero_10 libero_goal}
T0=$(date +%s); left() { echo $(( DEADLINE - ($(date +%s) - T0) )); }
export PYTHONUNBUFFERED=1
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/nvidia_smi.txt" 2>&1
{ echo "# python -m mjx_cf.scenes check $SUITES --trials 32   ($(head -2 "$OUT/nvidia_smi.txt" | tail -1), $(date -u +%F))"
  time timeout -k 5 $(( $(left) - 120 )) python -m mjx_cf.scenes check $SUITES --trials 32 2>&1 | grep -v -i warp
} > "$OUT/expert_check_32.txt" 2>&1
echo "check exit ${PIPESTATUS[0]}"; cat "$OUT/expert_check_32.txt"
s=$(( $(left) - 10 ))
if (( s >= 60 )); then
  timeout -k 5 $s python -m benchmarks.env_throughput --batches 4096 --steps 20 --c-batch 64 \
    --json "$OUT/env_throughput.json" 2>&1 | grep -v -i warp | tail -n 25
fi
ls -l "$OUT"
