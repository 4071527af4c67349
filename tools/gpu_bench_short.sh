#!/usr/bin/env bash
# The benchmark rows still missing on the GPU, in one device call (<= 600 s):
#   bash tools/gpu_bench_short.sh OUT [DEADLINE_S]  -> OUT/*.json, OUT/logs.tgz, OUT/nvidia_smi.txt (<= 8 files)
# Each benchmark runs under its own timeout, cut to what is left of DEADLINE_S (default 570);
# one that does not fit is skipped. A JSON is rewritten after each measurement, so a benchmark
# stopped by its timeout keeps what it measured.
set -u
OUT=${1:?out}; DEADLINE=${2:-570}; mkdir -p "$OUT"; LOG=/tmp/bench_logs; mkdir -p "$LOG"
T0=$(date +%s)
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/nvidia_smi.txt" 2>&1
b() {
  local s=$1 n=$2; shift 2
  local left=$(( DEADLINE - 10 - ($(date +%s) - T0) )); (( s > left )) && s=$left
  if (( s < 45 )); then echo "=== $n skipped ($s s left)"; return; fi
  echo "=== $n ($s s) $(date +%T)"
  timeout -k 5 "$s" python -m "benchmarks.$n" "$@" --json "$OUT/$n.json" > "$LOG/$n.log" 2>&1
  echo "exit $?"; grep -v -i warp "$LOG/$n.log" | tail -n 25
}
# the rows still missing after 2026-12-20 (the rows already measured are in benchmarks/README.md):
# issue 4's benchmark 1 at batch 256 and 1024 for both heads and its benchmark 2's loop mode, then
# issue 5's training rows; JAX physics (stage mujoco first: tools/gpu_warp_bench.sh --stage)
b 240 cag_step --batches 256,1024 --heads l1,flow --variants env,vla,cag_va,cag_tf,naive_va --steps 4 --repeats 1 --compile-threads 8
b 130 omega_sweep --trials 10 --modes loop --compile-threads 4
b 100 train_throughput --presets tiny,default,large --heads l1,flow --variants vla --steps 200
# fidelity (MJX vs C MuJoCo) is device-independent in what it measures: run it on CPU
tar -C "$LOG" -czf "$OUT/logs.tgz" .
ls -l "$OUT"
