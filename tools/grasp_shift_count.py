"""How often the expert's grasp differs from the plain centred one, at reset, over seeds.

    python tools/grasp_shift_count.py [SUITE ...] [--trials 32]

For every task x seed (evaluation rng of seed 0, the expert check's), and every on/in predicate's
subject that is a solid: whether `expert._grasp_pose` moves the grasp off the subject's centre to
clear a neighbour (`expert._clear_grasp`). Poses are the reset's (the subjects of a multi-step task
are taken where they start). Where nothing moves, the expert's trajectories are those of the expert
before the clear-of-neighbours grasp.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env
from mjx_cf.evaluate.runner import group_by_bucket, trial_rng
from mjx_cf.expert import expert as E
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes import registry


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("suite", nargs="*")
    ap.add_argument("--trials", type=int, default=32)
    args = ap.parse_args()
    suites = [registry.resolve_suite(s) for s in args.suite] or list(registry.SUITES)
    tasks = tuple(t for s in suites for t in registry.get_suite(s))
    total = moved_all = 0
    for key, group in group_by_bucket(tasks):
        scene = sc_compile.build_scene(key)
        env, st = Env(scene), E._static(scene)
        params = sc_compile.stack_params(
            [sc_compile.task_params(scene, t, i) for i, t in enumerate(group)]
        )
        index = jnp.asarray([t.index for t in group])

        def one(ti, trial, params=params, index=index, env=env, st=st):
            task = jax.tree.map(lambda x: x[ti], params)
            s = env.reset(task, trial_rng(0, index[ti], trial))
            moved = []
            for k in range(task.pred_op.shape[1]):
                subj = jnp.clip(task.pred_subj[0, k], 0)
                p, _ = E._slot_pose(env, s, subj)
                g, *_ = E._grasp_pose(env, s, st, subj)
                hg = jnp.asarray(st.handle_geom)[subj]
                handled = (hg >= 0) & (task.geom_size[jnp.clip(hg, 0), 0] > 2e-3)
                solid = ~jnp.asarray(st.is_container)[subj] & ~handled
                placed = (task.pred_op[0, k] == E.OP_ON) | (task.pred_op[0, k] == E.OP_IN)
                moved.append(solid & placed & jnp.any(g[:2] != p[:2]))
            return jnp.stack(moved).any()

        ti = np.repeat(np.arange(len(group), dtype=np.int32), args.trials)
        tr = np.tile(np.arange(args.trials, dtype=np.int32), len(group))
        m = np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(ti), jnp.asarray(tr)))
        print(f"bucket {key.name}: {m.sum()}/{m.size} task x seed pairs with a moved grasp")
        for i, t in enumerate(group):
            if n := m[ti == i].sum():
                print(f"  {t.suite} {t.index}: {n}/{args.trials}  ({t.instruction})")
        total, moved_all = total + m.size, moved_all + m.sum()
    print(f"all: {moved_all}/{total} task x seed pairs ({len(tasks)} tasks x {args.trials} seeds)")


if __name__ == "__main__":
    main()
