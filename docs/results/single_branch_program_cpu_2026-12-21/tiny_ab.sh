#!/usr/bin/env bash
# the tiny reproduce preset end to end on this CPU, before (1a917c3) and after (d8415f4) the
# single-branch variants became one program; fresh output dirs, so fresh JAX compile caches
set -u
for tag in new old; do
  if [ $tag = new ]; then SRC=/work/main; else SRC=/work/s21/old; fi
  rm -rf /tmp/ab_$tag
  ( cd $SRC && /usr/bin/time -f "$tag wall %e s" env PYTHONPATH=$SRC /work/venv/bin/python -m mjx_cf.reproduce --preset tiny --out /tmp/ab_$tag ) 2>&1 | grep -v -i warp | tail -4
done
