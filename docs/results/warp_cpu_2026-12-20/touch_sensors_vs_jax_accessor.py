# PYTHONPATH=<warp-lang site>:. python docs/results/warp_cpu_2026-12-20/touch_sensors_vs_jax_accessor.py 15   (-> touch_sensors_vs_jax_accessor.txt)
"""Touch parity: Warp contact-sensor flags vs the JAX accessor on the same states (expert
trajectories), Warp data made inside the vmap with one contact pool for the batch."""

import sys

import jax
import numpy as np
from mujoco import mjx

from mjx_cf.env import warp_backend as W
from mjx_cf.env.env import Env
from mjx_cf.evaluate.check import expert_trajectories
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

tasks = get_suite("libero_cf_spatial")[: int(sys.argv[1])]
key = C.merge_keys([C.bucket_key(t) for t in tasks])[0]
scene = C.build_scene(key)
metrics, qp, qv, ti, params = expert_trajectories(scene, tasks, 2, 0, snapshot_every=5)
print("jax expert success", metrics.faithful_success.mean())
wp = W.WarpPhysics.build(scene, 1)  # the data below is made here, sized for the whole batch
mjs = W.sensor_model(scene)
n_traj, n_snap = qp.shape[:2]
B = n_traj * n_snap
ncon = 220
env = Env(scene)


def flags(t, q, v):
    m = C.task_model(scene, t)
    d = mjx.forward(m, mjx.make_data(m).replace(qpos=q, qvel=v))
    fj = env._touch(d)
    wd = mjx.make_data(mjs, impl="warp", naconmax=B * ncon, njmax=1082).replace(
        qpos=d.qpos, qvel=d.qvel, ctrl=d.ctrl, **{k: getattr(d, k) for k in W.STATIC_POSE_FIELDS}
    )
    wd = mjx.forward(wp.task_model(t), wd)
    return fj, wp.touch_per_finger(wd)


rows = np.repeat(ti, n_snap)
tp = jax.tree.map(lambda x: np.asarray(x)[rows], params)
fj, fw = jax.jit(jax.vmap(flags))(tp, qp.reshape(-1, qp.shape[-1]), qv.reshape(-1, qv.shape[-1]))
fj, fw = np.asarray(fj), np.asarray(fw)
print(
    "states",
    fj.shape[0],
    "agree",
    (fj == fw).all(axis=(1, 2)).sum(),
    "touch flags jax",
    fj.sum(),
    "warp",
    fw.sum(),
    "flag agree",
    (fj == fw).sum(),
    "/",
    fj.size,
)
