"""A task in its own bucket vs in a union of buckets (`scenes.compile.union_key`): reset, then 30
control steps of one fixed action, 4 trials of CF-Long's microwave task; prints the largest
differences of the objects' qpos, the gripper's and the observation (the numbers docs/USAGE.md
quotes; tests/test_packing.py checks the same at looser tolerances).

    python tools/union_parity_probe.py
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env
from mjx_cf.evaluate.runner import group_by_bucket, trial_rng
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

STEPS, TRIALS = 30, 4
ACTION = jnp.array([0.3, -0.2, -0.5, 0.0, 0.0, 0.0, -1.0], jnp.float32)


def rollout(key, own, task):
    scene = C.build_scene(key)
    env = Env(scene)
    p = jax.tree.map(jnp.asarray, C.task_params(scene, task, task.index, own=own))

    def one(rng):
        s = env.reset(p, rng)
        q0, obs0 = s.data.qpos, env.observe(s)

        def body(s, _):
            s = env.step(s, ACTION)
            return s, env.observe(s)["objects"]

        s, obs = jax.lax.scan(body, s, None, STEPS)
        return q0, obs0, s.data.qpos, obs

    rngs = jax.vmap(lambda i: trial_rng(7, task.index, i))(jnp.arange(TRIALS))
    return scene, jax.tree.map(np.asarray, jax.jit(jax.vmap(one))(rngs))


def main() -> None:
    buckets = {k.name: (k, sub) for k, sub in group_by_bucket(get_suite("libero_cf_long"))}
    own, (task, *_) = buckets["microwave|solidx2"]
    other, _ = buckets["white_cabinet+wine_rack|open_containerx1,solidx1"]
    union = C.union_key([other, own])
    (sa, a), (sb, b) = rollout(own, None, task), rollout(union, own, task)
    print(f"{task.name}: own {own.name} vs union {union.name}, {TRIALS} trials")
    for name, s in C.slot_assignment(sa, task).items():
        qa, qb = sa.slot_qpos[s], sb.slot_qpos[C.slot_assignment(sb, task)[name]]
        d0 = np.abs(a[0][:, qa : qa + 7] - b[0][:, qb : qb + 7]).max()
        d1 = np.abs(a[2][:, qa : qa + 7] - b[2][:, qb : qb + 7]).max()
        print(f"  {name}: qpos after reset {d0:.2e}, after {STEPS} steps {d1:.2e}")
    print(
        f"  gripper qpos after {STEPS} steps {np.abs(a[2][:, sa.gripper_qpos] - b[2][:, sb.gripper_qpos]).max():.2e}"
    )
    print(f"  observation after reset: objects equal {bool((a[1]['objects'] == b[1]['objects']).all())}, "
          f"mask equal {bool((a[1]['object_mask'] == b[1]['object_mask']).all())}; "
          f"objects over the steps {np.abs(a[3] - b[3]).max():.2e}")  # fmt: skip


if __name__ == "__main__":
    main()
