#!/usr/bin/env bash
# The tiny reproduce preset end to end on this CPU, before (1a917c3) and after (d8415f4) the
# single-branch variants became one program; fresh output dirs, so fresh JAX compile caches.
# Run from the repository root with the project's venv active:
#   bash docs/results/single_branch_program_cpu_2026-12-21/tiny_ab.sh
# then: python docs/results/single_branch_program_cpu_2026-12-21/compare_records.py /tmp/ab_old /tmp/ab_new
set -u
ROOT=$PWD
for tag in new old; do
  if [ $tag = new ]; then REV=d8415f4; else REV=1a917c3; fi
  SRC=/tmp/ab_src_$tag; rm -rf "$SRC" /tmp/ab_$tag
  git -C "$ROOT" worktree add -q --detach "$SRC" $REV
  ( cd "$SRC" && /usr/bin/time -f "$tag wall %e s" python -m mjx_cf.reproduce --preset tiny --out /tmp/ab_$tag ) 2>&1 \
    | grep -v -i warp | tail -4
  git -C "$ROOT" worktree remove --force "$SRC"
done
