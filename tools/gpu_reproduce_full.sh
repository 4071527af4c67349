#!/usr/bin/env bash
# The full reproduce preset (issue 6: all suites, 50 trials per task, 9-point omega grid, both
# heads, R1-R5) on one GPU with MuJoCo Warp, in commands under the device's 10-minute limit.
# Stage Warp first (tools/gpu_warp_bench.sh: one carried call per part, ~5 s apiece on a warm
# machine, and one more with .warp/kcache.tar.xz if you have it), then:
#   bash tools/gpu_reproduce_full.sh OUT MINUTES     # `reproduce --resume --max-minutes MINUTES`
#                                                    # (default 8.5) in the foreground
# A run longer than one call goes detached as a job of tools/gpu_queue.sh (one process across
# calls, each program compiled once), e.g. the job line of tools/gpu_queue_s34.jobs that ran the
# flow head's full preset in one 998-s job on an H100 (2026-12-23):
#   NAME 1700 python -m mjx_cf.reproduce --preset full --impl warp --out $JOB/run --max-minutes $(( (${QDEADLINE:?} - $(date +%s)) / 60 ))
# with QDEADLINE (a `date +%s` value) exported by the call that starts the queue; the queue
# returns OUT/NAME.tgz (NAME/run inside). To continue a returned run in a later session, carry
# the archive and, in the call that starts the queue, `tar -C /tmp/gpuq -xzf NAME.tgz && rm
# /tmp/gpuq/NAME/rc`, with --resume on the job line. (This script's own detached mode, WAIT_S,
# which sessions 31-32 used, gave way to the queue in session 34: the same start-and-wait logic
# twice.)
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
# At the end of each call (KCACHE=0 skips it) two caches come back for the next fresh machine,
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
python3 -m mjx_cf.reproduce --preset "$PRESET" --impl "$IMPL" --out "$RUN" "${RESUME[@]}" --max-minutes "$MIN" \
  > /tmp/repro_$PRESET.log 2>&1
rc=$?
echo "reproduce exit $rc (0 done, 3 stopped at the time budget: call again)"
grep -v -i "overflow\|To disable\|^Module\|iterations limit\|^Warp 1\|CUDA Toolkit\|Devices:\|\"cpu\"\|\"cuda\|Kernel cache\|/root/.cache" \
  /tmp/repro_$PRESET.log | tr '\r' '\n' | grep -v "^trials:" | tail -n 40
grep -v -i "overflow\|iterations limit\|^Module" /tmp/repro_$PRESET.log | tr '\r' '\n' | grep -v "^trials:" > "$RUN/console_$(date +%H%M%S).log"
. "$(dirname "$0")/device_send.sh"  # send FILE NAME: into OUT, in 15-MB parts if larger
tar -C "$RUN" --exclude=./.jax_cache -czf /tmp/run_$PRESET.tar.gz . && send /tmp/run_$PRESET.tar.gz $PRESET.tar.gz
[ -f "$RUN/REPRODUCTION.md" ] && cp "$RUN/REPRODUCTION.md" "$OUT/"
# at the end of each call (KCACHE=0 skips it: xz takes a while), for the next fresh machine:
# Warp's kernel cache (each bucket's specialised kernels) and the run's JAX compile cache (the
# compiled programs; used only by the same GPU model and versions), when they fit
if [ "${KCACHE:-1}" = 1 ]; then
  [ -d "$HOME/.cache/warp" ] && tar -C "$HOME/.cache/warp" -cf - . | xz -T0 > /tmp/kcache.tar.xz && send /tmp/kcache.tar.xz kcache.tar.xz
  if [ -d "$RUN/.jax_cache" ]; then
    echo "JAX compile cache: $(du -sh "$RUN/.jax_cache" | cut -f1), $(ls "$RUN/.jax_cache" | wc -l) entries"
    tar -C "$RUN/.jax_cache" -cf - . | xz -T0 > /tmp/jaxcache.tar.xz && send /tmp/jaxcache.tar.xz jaxcache.tar.xz
  fi
fi
exit $rc
