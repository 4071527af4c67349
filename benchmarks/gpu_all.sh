#!/usr/bin/env bash
# Benchmarks 1-4 on one GPU in ONE command of at most 600 s; every JSON and log under OUT.
#
#   bash benchmarks/gpu_all.sh OUT           # the main set: timeouts sum to 535 s (+5 s grace each)
#   bash benchmarks/gpu_all.sh OUT extra     # a second command: full-scale omega sweep and suite
#
# Run from anywhere; it changes to the repository root. `python` must import mjx_cf and a CUDA
# jax (override with PYTHON=...). Each benchmark rewrites its JSON after every measurement, so a
# benchmark stopped by its timeout still leaves what it measured (its "complete" field is false).
#
# Budget (main set). GPU compiles are 15-40 s per program (the rollout programs more), so each
# benchmark compiles its programs up front on several threads (XLA compiles release the GIL):
#   cag_step          170 s  3 rollout programs (13 variant branches in each) + 36 policy-only ones
#   omega_sweep       105 s  CF-Spatial x 10 trials x 6 omegas (900 trials): vmapped vs loop,
#                            2 programs; full scale (50 trials) is run by `extra`
#   suite_throughput  170 s  whole LIBERO-CF (7 programs, one per bucket), 10 trials/task, CAG-VA
#   fidelity           90 s  as many buckets as fit (the largest first: 34 tasks); 2 programs each
# The split is an estimate (compile times on the GPU host are not measured yet): read each
# log's last lines, and move seconds between the four where one timed out with time left over.
set -u
OUT=${1:?usage: bash benchmarks/gpu_all.sh OUT [main|extra]}
PART=${2:-main}
PY=${PYTHON:-python}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
cd "$(dirname "$0")/.."

run() {  # run SECONDS NAME ARGS...: one benchmark under a timeout, JSON and log into OUT
    local seconds=$1 name=$2 tag=$3
    shift 3
    local start rc
    start=$(date +%s)
    echo "=== $name$tag (timeout ${seconds} s) $(date +%T)"
    timeout -k 5 "$seconds" "$PY" -m "benchmarks.$name" "$@" --json "$OUT/$name$tag.json" \
        >"$OUT/$name$tag.log" 2>&1
    rc=$?
    tail -n 30 "$OUT/$name$tag.log"
    echo "=== $name$tag: exit $rc after $(($(date +%s) - start)) s$([ "$rc" = 124 ] && echo ' (timed out: partial JSON)')"
}

{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true; } >"$OUT/nvidia_smi.txt" 2>&1
T0=$(date +%s)
if [ "$PART" = main ]; then
    run 170 cag_step "" --batches 1024,4096,16384 --heads l1,flow --steps 4 --repeats 1 --compile-threads 4
    run 105 omega_sweep "" --trials 10 --modes vmap,loop --compile-threads 2
    run 170 suite_throughput "" --trials 10 --compile-threads 10
    run 90 fidelity "" --trials 2 --steps 40
elif [ "$PART" = extra ]; then
    run 200 omega_sweep _full --trials 50 --modes vmap,recompile --recompile-points 1 --compile-threads 2
    run 250 suite_throughput _full --trials 50 --compile-threads 10
    run 90 cag_step _small --batches 1,16,256 --heads l1 --steps 4 --repeats 2 --compile-threads 3
else
    echo "unknown part $PART (main or extra)" >&2
    exit 2
fi
echo "=== all done in $(($(date +%s) - T0)) s; JSON in $OUT"
ls -l "$OUT"
