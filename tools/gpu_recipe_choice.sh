#!/usr/bin/env bash
# Chooses among bundle recipes on the validation seed, on one GPU, in resumable device calls:
#   CANDS='NAME:SET;NAME:SET' [SEED=101] [OMEGA=1.5,2,3] [TRIALS=10] bash tools/gpu_recipe_choice.sh OUT DEADLINE_S
# (SET: `python -m mjx_cf.bundle --set` overrides of the `default` preset, space separated, may be
#  empty; mujoco staged first: tools/gpu_warp_bench.sh --stage, PYTHONPATH=/tmp/site:$PWD)
# For each candidate, in order:
# 1. trains its L1 family in runs/choice/NAME (`--preset default --set heads=l1 SET --export`;
#    the first candidate's demo groups are copied into the others' data/*.parts first, so every
#    candidate trains on the same demos); a NAME whose runs/choice/NAME/export holds vla_l1 and
#    va_l1 already (e.g. carried from an earlier call) is evaluated as it is;
# 2. evaluates that VLA on seed SEED: in-domain success on the four LIBERO suites (no guidance)
#    and CF-Spatial grounding / success unguided, with CAG-TF and with CAG-VA (its own VA prior)
#    at OMEGA.
# Runs resume: call again with the same CANDS (a finished sweep is skipped, an unfinished one
# continues from its last chunk).
# writes OUT/NAME/{bundle.log,ck.tgz.part*,in.log,cf.log,in.tgz,cf.tgz}
set -uo pipefail
OUT=${1:?out dir}; DEADLINE=${2:-560}; SEED=${SEED:-101}; OMEGA=${OMEGA:-1.5,2,3}; TRIALS=${TRIALS:-10}
T0=$(date +%s); left() { echo $(( DEADLINE - ($(date +%s) - T0) )); }
export PYTHONUNBUFFERED=1
PY=${PYTHON:-python3}; ROOT=$PWD/runs/choice; FIRST=
mkdir -p "$OUT" "$ROOT"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt"
sweep() {  # NAME KIND ARGS...: one resumable sweep of a candidate, its report tarred into OUT
  local name=$1 kind=$2; shift 2; local run=$ROOT/$name/eval_$kind R=--overwrite
  [ -f "$run/run.json" ] && R=--resume
  [ -f "$run/DONE" ] && return 0
  [ "$(left)" -gt 60 ] || { echo "$name $kind: no time left this call: call again to resume"; return 0; }
  { time timeout $(( $(left) - 10 )) $PY -m mjx_cf.sweep --out "$run" $R --seed "$SEED" \
      --trials "$TRIALS" --chunk-size 4096 --policy "$ROOT/$name/export/vla_l1" "$@" ; } 2>&1 \
    | grep -v -i "warp\|trial/s\]\|trials_per_s" > "$OUT/$name/$kind.log"
  [ "${PIPESTATUS[0]}" = 0 ] && touch "$run/DONE"
  tar -C "$run" -czf "$OUT/$name/$kind.tgz" $(cd "$run" && ls -d report.md results.json trials.csv run.json tables 2>/dev/null)
}
IFS=';' read -ra CANDS <<< "${CANDS:?CANDS='NAME:SET;...'}"
for c in "${CANDS[@]}"; do
  name=${c%%:*}; set=${c#*:}; W=$ROOT/$name; mkdir -p "$OUT/$name" "$W/data"
  if [ ! -d "$W/export/vla_l1" ] || [ ! -d "$W/export/va_l1" ]; then
    [ -n "$FIRST" ] && for p in "$ROOT/$FIRST"/data/*.parts; do [ -d "$p" ] && cp -r --update=none "$p" "$W/data/"; done
    { time timeout $(( $(left) - 20 )) $PY -m mjx_cf.bundle --work "$W" --preset default --jobs 4 \
        --export --set heads=l1 $set ; } 2>&1 | grep -v -i "warp\|it/s\]\|ep/s\]" > "$OUT/$name/bundle.log"
    rc=${PIPESTATUS[0]}
    [ "$rc" = 0 ] || { echo "$name: bundle unfinished (exit $rc): call again to resume"; ls -la "$OUT"/*; exit 0; }
    tar -czf - mjx_cf/checkpoints | split -b 15M - "$OUT/$name/ck.tgz.part"  # a file over 16 MiB does not come back
  fi
  [ -z "$FIRST" ] && ls -d "$W"/data/*.parts >/dev/null 2>&1 && FIRST=$name
  sweep "$name" in --suite libero_spatial libero_object libero_goal libero_10 --guidance none
  sweep "$name" cf --suite cf_spatial --guidance none tf va --omega "$OMEGA" --prior "$W/export/va_l1"
  [ "$(left)" -gt 40 ] || { echo "out of time after $name: call again to resume"; break; }
done
grep -h -A12 "Average\|CF-Spatial Faithful" "$OUT"/*/in.log "$OUT"/*/cf.log 2>/dev/null | grep "│" || true
ls -la "$OUT"/*
