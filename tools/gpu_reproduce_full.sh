#!/usr/bin/env bash
# The full reproduce preset (issue 6: all suites, 50 trials per task, 9-point omega grid, both
# heads, R1-R5) on one GPU with MuJoCo Warp, in commands under the device's 10-minute limit.
# Stage Warp first (tools/gpu_warp_bench.sh, one carried call per part), then, in each later call:
#   bash tools/gpu_reproduce_full.sh OUT [MINUTES]          # carry [.repro/$PRESET.tar.gz] if it exists
# It continues the run in /tmp/repro_full (kept while the machine stays warm), or on a fresh
# machine the run carried back as .repro/$PRESET.tar.gz (git-ignored), for MINUTES (default 8.5)
# of `reproduce --resume --max-minutes`, and leaves OUT/full.tar.gz (the run without its JAX
# compile cache): save it as .repro/$PRESET.tar.gz for the next call or session. OUT holds at
# most 8 files, so the report comes back inside that tarball and as OUT/REPRODUCTION.md.
# Planned work (`python tools/reproduce_plan.py full`, on a CPU, 2026-12-21): 90,500 trials in
# 122 units, 28 distinct programs (2 heads x {single-branch, two-branch} x 7 buckets), 180
# chunks of 270-1,890 trials (each bucket's size minimises its padded cost, chunk_overhead_trials
# = 1,000) that stop at their trials' longest horizon: modelled at 927 s of running on an H200
# with Warp, plus the compiles (8 programs per wave, a time check between waves; in the run's
# compile cache, kept in /tmp/repro_full while the machine is warm, not in the tarball: a fresh
# machine compiles again). The first GPU run (H200, 2026-12-21, the plan before: 460 chunks of
# 50-250 trials, 4-6 s each whatever their size) did 184 chunks in 3 commands:
# benchmarks/results/reproduce_full_chunks_warp_h200_2026-12-21.txt.
# The next wave's programs compile in threads while this wave's chunks run (first tried on a CPU
# with warp-lang, 2026-12-21; on a GPU not yet): if a call fails inside Warp, run it again with
# MJX_CF_COMPILE_AHEAD=0 before the script, which turns that off.
# Warp's kernel cache (> 40 MB once every bucket's kernels are in it) comes back as
# OUT/kcache.part0, part1, ... (15 MB each: the device returns files of 16 MiB at most):
#   cat kcache.part* > .warp/kcache.tar.xz, and carry it alone in one more staging call
#   (`bash tools/gpu_warp_bench.sh --stage` unpacks it) before the first reproduce call.
set -u
OUT=${1:?out}; MIN=${2:-8.5}; PRESET=${PRESET:-full}; IMPL=${IMPL:-warp}  # PRESET=tiny IMPL=jax: a CPU smoke run
export PYTHONPATH=/tmp/warpsite:/tmp/site:$PWD PYTHONUNBUFFERED=1
RUN=/tmp/repro_$PRESET
untar() { python3 -c "import sys, tarfile; tarfile.open(sys.argv[1]).extractall(sys.argv[2], filter='data')" "$1" "$2"; }
if [ ! -f "$RUN/run.json" ] && [ -f .repro/$PRESET.tar.gz ]; then
  mkdir -p "$RUN" && untar .repro/$PRESET.tar.gz "$RUN" || exit 2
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
tar -C "$RUN" --exclude=./.jax_cache -czf "$OUT/$PRESET.tar.gz" . && ls -l "$OUT/$PRESET.tar.gz"
[ -f "$RUN/REPRODUCTION.md" ] && cp "$RUN/REPRODUCTION.md" "$OUT/"
# the Warp kernel cache, with each bucket's specialised kernels, for the next fresh machine (see
# above): in 15 MB parts, at most 4 (OUT holds at most 8 files)
tar -C "$HOME/.cache/warp" -cJf /tmp/kcache.tar.xz . 2>/dev/null \
  && [ "$(stat -c %s /tmp/kcache.tar.xz)" -lt 60000000 ] \
  && split -b 15000000 -d -a 1 /tmp/kcache.tar.xz "$OUT/kcache.part" && ls -l "$OUT"/kcache.part*
exit $rc
