#!/usr/bin/env bash
# The full reproduce preset (issue 6: all suites, 50 trials per task, 9-point omega grid, both
# heads, R1-R5) on one GPU with MuJoCo Warp, in commands under the device's 10-minute limit.
# Stage Warp first (tools/gpu_warp_bench.sh: 4 carried calls of one part each, ~5 s apiece on a
# warm machine, and a fifth with .warp/kcache.tar.xz if you have it), then:
#   WAIT_S=540 bash tools/gpu_reproduce_full.sh OUT MINUTES      # and the same again, at once,
# until it prints exit 0 or 3. Detached (WAIT_S set): the first call starts the run in its own
# process session (the device keeps it running between calls until the machine goes back) with
# `--max-minutes MINUTES` for the whole run (leave ~2 min of the session's device time for the
# last call), then waits up to WAIT_S seconds; each later call waits again. One process compiles
# each program once: nothing is lost to restarts. Without WAIT_S each call runs
# `reproduce --resume --max-minutes MINUTES` (default 8.5) in the foreground.
# The run lives in /tmp/repro_full while the machine stays warm. On a fresh machine it continues
# from REPRO_FROM (default .repro/$PRESET.tar.gz, git-ignored: carry it, or commit a partial run
# under docs/results/ for a later session, as session 31 did; it travels with the tree).
# Every call leaves OUT/full.tar.gz (the run without its JAX compile cache; in 15-MB parts past
# 15 MB: cat full.tar.gz.part* > full.tar.gz): save it as .repro/$PRESET.tar.gz for the next call or session, and OUT/REPRODUCTION.md
# when the report exists.
# Planned work (`python tools/reproduce_plan.py full`, on a CPU, 2026-12-21): 90,500 trials in
# 122 units, 28 distinct programs (2 heads x {single-branch, two-branch} x 7 buckets), 180
# chunks of 270-1,890 trials (each bucket's size minimises its padded cost, chunk_overhead_trials
# = 1,000) that stop at their trials' longest horizon: modelled at 927 s of running on an H200
# with Warp, plus the compiles (8 programs per wave, a time check between waves). The first GPU
# run (H200, 2026-12-21, the plan before: 460 chunks of 50-250 trials) did 184 chunks in 3
# commands: benchmarks/results/reproduce_full_chunks_warp_h200_2026-12-21.txt. The second
# (H100, 2026-12-23, this plan, detached): 77 of phase 1's 114 chunks in 19.5 min
# (docs/results/reproduce_full_h100_2026-12-23/); the same day on an H200 the other 103 in
# 18.6 min with Warp's kernel cache carried: the report is docs/results/reproduce_full_2026-12-23/.
# Programs do not compile ahead beside a running chunk for Warp on a GPU
# (`warp_backend.compiles_may_overlap_runs`: the first call of 2026-12-23 failed that way).
# When the run has stopped (or with KCACHE=1) two caches come back for the next fresh machine,
# each as NAME or NAME.part0, part1, ... of 15 MB (the device returns files of 16 MiB at most,
# 8 files at most; a cache that does not fit is named and left): Warp's kernel cache (23.5 MB
# xz on 2026-12-23): cat kcache.tar.xz.part* > .warp/kcache.tar.xz, and carry it alone in one
# more staging call (`bash tools/gpu_warp_bench.sh --stage` unpacks it); and the run's JAX
# compile cache (its compiled programs, which a later run on the same GPU model and versions
# reads instead of compiling; not yet tried): cat jaxcache.tar.xz.part* > .repro/jaxcache.tar.xz,
# carry it (in parts if need be) in a staging call and there
#   mkdir -p /tmp/repro_full/.jax_cache && tar -xJf .repro/jaxcache.tar.xz -C /tmp/repro_full/.jax_cache
set -u
OUT=${1:?out}; MIN=${2:-8.5}; PRESET=${PRESET:-full}; IMPL=${IMPL:-warp}  # PRESET=tiny IMPL=jax: a CPU smoke run
export PYTHONPATH=/tmp/warpsite:/tmp/site:$PWD PYTHONUNBUFFERED=1
RUN=/tmp/repro_$PRESET
untar() { python3 -c "import sys, tarfile; tarfile.open(sys.argv[1]).extractall(sys.argv[2], filter='data')" "$1" "$2"; }
FROM=${REPRO_FROM:-.repro/$PRESET.tar.gz}
if [ ! -f "$RUN/run.json" ] && [ -f "$FROM" ]; then
  mkdir -p "$RUN" && untar "$FROM" "$RUN" || exit 2
  echo "continuing the carried run ($(du -sh "$RUN" | cut -f1))"
fi
RESUME=(); [ -f "$RUN/run.json" ] && RESUME=(--resume)
mkdir -p "$OUT"
if [ -n "${WAIT_S:-}" ]; then
  # detached (WAIT_S set; see above): start the run unless it runs already or has finished,
  # wait for it up to WAIT_S seconds, return what it has so far
  PIDF=/tmp/repro_$PRESET.pid
  if [ -f "$PIDF" ] && kill -0 "$(cat "$PIDF")" 2>/dev/null; then
    echo "the run is going on (pid $(cat "$PIDF"))"
  elif [ "$(cat /tmp/repro_$PRESET.rc 2>/dev/null)" = 0 ]; then
    echo "the detached run has finished (exit 0)"
  else
    [ -f "$PIDF" ] && { echo "the previous detached run ended (exit $(cat /tmp/repro_$PRESET.rc 2>/dev/null || echo '?')); continuing it"; RESUME=(--resume); }
    setsid bash -c 'python3 -m mjx_cf.reproduce "$@" > /tmp/repro_'"$PRESET"'.log 2>&1; echo $? > /tmp/repro_'"$PRESET"'.rc' _ \
      --preset "$PRESET" --impl "$IMPL" --out "$RUN" "${RESUME[@]}" --max-minutes "$MIN" < /dev/null > /dev/null 2>&1 &
    echo $! > "$PIDF"; rm -f /tmp/repro_$PRESET.rc; echo "started the run (pid $(cat "$PIDF"), --max-minutes $MIN)"
  fi
  T0=$(date +%s)
  while kill -0 "$(cat "$PIDF")" 2>/dev/null && (( $(date +%s) - T0 < WAIT_S )); do sleep 5; done
  if [ -f /tmp/repro_$PRESET.rc ]; then rc=$(cat /tmp/repro_$PRESET.rc); else rc=4; fi
  echo "reproduce: $( [ "$rc" = 4 ] && echo 'still running' || echo "exit $rc") after this call's $(( $(date +%s) - T0 )) s; chunks written: $(find "$RUN" -name 'chunk_*.json' 2>/dev/null | wc -l)"
else
  python3 -m mjx_cf.reproduce --preset "$PRESET" --impl "$IMPL" --out "$RUN" "${RESUME[@]}" --max-minutes "$MIN" \
    > /tmp/repro_$PRESET.log 2>&1
  rc=$?
fi
echo "reproduce exit $rc (0 done, 3 stopped at the time budget: call again; 4 still running, detached)"
grep -v -i "overflow\|To disable\|^Module\|iterations limit\|^Warp 1\|CUDA Toolkit\|Devices:\|\"cpu\"\|\"cuda\|Kernel cache\|/root/.cache" \
  /tmp/repro_$PRESET.log | tr '\r' '\n' | grep -v "^trials:" | tail -n 40
grep -v -i "overflow\|iterations limit\|^Module" /tmp/repro_$PRESET.log | tr '\r' '\n' | grep -v "^trials:" > "$RUN/console_$(date +%H%M%S).log"
. "$(dirname "$0")/device_send.sh"  # send FILE NAME: into OUT, in 15-MB parts if larger
tar -C "$RUN" --exclude=./.jax_cache -czf /tmp/run_$PRESET.tar.gz . && send /tmp/run_$PRESET.tar.gz $PRESET.tar.gz
[ -f "$RUN/REPRODUCTION.md" ] && cp "$RUN/REPRODUCTION.md" "$OUT/"
# once the run has stopped (or with KCACHE=1: xz takes a while), for the next fresh machine:
# Warp's kernel cache (each bucket's specialised kernels) and the run's JAX compile cache (the
# compiled programs; used only by the same GPU model and versions), when they fit
if [ "$rc" != 4 ] || [ "${KCACHE:-0}" = 1 ]; then
  [ -d "$HOME/.cache/warp" ] && tar -C "$HOME/.cache/warp" -cf - . | xz -T0 > /tmp/kcache.tar.xz && send /tmp/kcache.tar.xz kcache.tar.xz
  if [ -d "$RUN/.jax_cache" ]; then
    echo "JAX compile cache: $(du -sh "$RUN/.jax_cache" | cut -f1), $(ls "$RUN/.jax_cache" | wc -l) entries"
    tar -C "$RUN/.jax_cache" -cf - . | xz -T0 > /tmp/jaxcache.tar.xz && send /tmp/jaxcache.tar.xz jaxcache.tar.xz
  fi
fi
exit $rc
