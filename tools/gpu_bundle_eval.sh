#!/usr/bin/env bash
# The GPU recipe end to end in resumable device calls (each <= 10 min, machine kept warm):
#   [SET='heads=l1 ...'] [GUIDANCE='none'] [HEAD=both] [EVAL_SEED=101] [OMEGA=1.5,2,3] [BUNDLE_WORK=dir EVAL_RUN=dir] bash tools/gpu_bundle_eval.sh OUT DEADLINE_S [TRIALS]
#   (SET: bundle --set overrides; GUIDANCE: the sweep's --guidance, default none va vision_only
#   language_only; HEAD: the sweep's --head, default l1 (both: l1 and flow, as trained by default);
#   EVAL_SEED: the sweep's --seed, default 7 (101: the validation seed, to choose a
#   recipe on); BUNDLE_WORK / EVAL_RUN: another recipe's dirs, its demo groups reused when
#   runs/gpu_bundle/data/*.parts is copied into BUNDLE_WORK/data first (done here from
#   runs/parts/data/*.parts when the work dir has none: carry runs/parts to a fresh machine); finish one recipe's calls
#   before the other's: both export into mjx_cf/checkpoints, which the sweep evaluates;
#   mujoco staged first: tools/gpu_warp_bench.sh --stage, PYTHONPATH=/tmp/site:$PWD)
# 1. trains the `default` bundle preset (python -m mjx_cf.bundle; demo groups and finished runs
#    are cached in runs/gpu_bundle, so a call that runs out of time resumes in the next one),
# 2. once it is exported, evaluates those checkpoints (L1 head, seed EVAL_SEED) on CF-Spatial
#    and the in-domain tasks of all four LIBERO suites (issue 3's >= 80% target): no guidance,
#    CAG-VA at OMEGA (default 1.5 and 2, the scales chosen on validation seed 101 for the
#    previous bundle's CPU checkpoints), and Tab. I's V only / L only
#    (chunks in runs/gpu_eval: resumed by the next call).
# writes OUT/bundle.log, OUT/checkpoints.tgz.part*, OUT/manifests.tgz, OUT/sweep.log, OUT/report.tgz
set -uo pipefail
OUT=${1:?out dir}; DEADLINE=${2:-560}; TRIALS=${3:-10}; GUIDANCE=${GUIDANCE:-none va vision_only language_only}
T0=$(date +%s); left() { echo $(( DEADLINE - ($(date +%s) - T0) )); }
export PYTHONUNBUFFERED=1; PY=${PYTHON:-python3}  # the device image has python3, not always python
WORK=${BUNDLE_WORK:-$PWD/runs/gpu_bundle}; RUN=${EVAL_RUN:-$PWD/runs/gpu_eval}
mkdir -p "$OUT" "$WORK"
# demo groups carried in runs/parts/data (a fresh machine has no work dir): the recipe starts
# from them instead of ~4 min of expert demos
if [ -d runs/parts/data ] && ! ls "$WORK"/data/*.parts >/dev/null 2>&1; then
  mkdir -p "$WORK/data" && cp -r runs/parts/data/*.parts "$WORK/data/" && echo "demo groups from runs/parts/data"
fi
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
{ time timeout $(( $(left) - 30 )) $PY -m mjx_cf.bundle --work "$WORK" --preset default --jobs 4 --export ${SET:+--set $SET} ; } 2>&1 \
  | grep -v -i "warp\|it/s\]\|ep/s\]" | tee -a "$OUT/bundle.log"
rc=${PIPESTATUS[0]}
tar -C "$WORK" -czf "$OUT/manifests.tgz" $(cd "$WORK" && ls data/*/manifest.json runs/*/DONE 2>/dev/null)
if [ "$rc" != 0 ]; then echo "bundle unfinished (exit $rc): call again to resume"; ls -la "$OUT"; exit 0; fi
# in parts of 15 MB (a file over 16 MiB does not come back): cat checkpoints.tgz.part* | tar -xz
tar -czf - mjx_cf/checkpoints | split -b 15M - "$OUT/checkpoints.tgz.part"
if [ -f "$RUN/run.json" ]; then R=--resume; else R=--overwrite; fi
{ time timeout $(( $(left) - 15 )) $PY -m mjx_cf.sweep --out "$RUN" $R --suite cf_spatial libero_spatial libero_object libero_goal libero_10 \
    --trials "$TRIALS" --omega "${OMEGA:-1.5,2}" --guidance $GUIDANCE --head "${HEAD:-l1}" --seed "${EVAL_SEED:-7}" --chunk-size 4096 ; } 2>&1 \
  | grep -v -i "warp\|trial/s\]\|trials_per_s" | tee -a "$OUT/sweep.log"
tar -C "$RUN" -czf "$OUT/report.tgz" $(cd "$RUN" && ls -d report.md results.json trials.csv run.json tables figures chunks 2>/dev/null)
ls -la "$OUT"
