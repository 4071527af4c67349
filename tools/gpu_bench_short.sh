#!/usr/bin/env bash
# The benchmarks' main set with shorter timeouts (for a device call with little time left):
#   bash tools/gpu_bench_short.sh OUT   -> OUT/*.json, OUT/logs.tgz, OUT/nvidia_smi.txt (<= 8 files)
set -u
OUT=${1:?out}; mkdir -p "$OUT"; LOG=/tmp/bench_logs; mkdir -p "$LOG"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/nvidia_smi.txt" 2>&1
b() { local s=$1 n=$2; shift 2; echo "=== $n ($s s) $(date +%T)"; timeout -k 5 "$s" python -m "benchmarks.$n" "$@" --json "$OUT/$n.json" > "$LOG/$n.log" 2>&1; echo "exit $?"; grep -v -i warp "$LOG/$n.log" | tail -n 25; }
b 110 cag_step --batches 1024,4096,16384 --heads l1,flow --steps 4 --repeats 1 --compile-threads 4
b 60 omega_sweep --trials 10 --modes vmap,loop --compile-threads 2
b 80 suite_throughput --trials 10 --compile-threads 10
b 60 env_throughput --batches 1024,4096,16384 --steps 20 --c-batch 1024
# fidelity (MJX vs C MuJoCo) is device-independent in what it measures: run it on CPU
tar -C "$LOG" -czf "$OUT/logs.tgz" .
ls -l "$OUT"
