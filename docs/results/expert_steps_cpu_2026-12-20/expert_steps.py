"""Control steps the scripted expert needs per in-domain task (first faithful success), on the
JAX backend: what a demo episode length must cover.

    python docs/results/expert_steps_cpu_2026-12-20/expert_steps.py libero_goal 4
"""

import sys

import numpy as np

from mjx_cf.evaluate.check import expert_trajectories
from mjx_cf.evaluate.runner import group_by_bucket
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

suite, trials = sys.argv[1], int(sys.argv[2])
for key, tasks in group_by_bucket(get_suite(suite)):
    scene = C.build_scene(key)
    m, *_ = expert_trajectories(scene, tasks, trials, 0, snapshot_every=50)
    ok = np.asarray(m.faithful_success).reshape(len(tasks), trials)
    st = np.asarray(m.faithful_success_step).reshape(len(tasks), trials)
    for t, o, s in zip(tasks, ok, st, strict=True):
        print(
            f"{t.suite}/{t.index:<3d} horizon {t.max_steps:3d}  success {o.sum()}/{trials}  steps {sorted(s[o].tolist())}  {t.instruction}",
            flush=True,
        )
