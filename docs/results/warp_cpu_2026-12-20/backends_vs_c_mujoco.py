"""MJX-JAX and MuJoCo Warp against C MuJoCo from the same start states (the physics of
benchmarks/physics_backends.py: per-trial task fields, the same control law).

    PYTHONPATH=<warp-lang site>:. python docs/results/warp_cpu_2026-12-20/backends_vs_c_mujoco.py 48 3
prints, per trial, the largest |qpos| deviation of each backend from C MuJoCo after STEPS control steps.
"""

import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from benchmarks import physics_backends as P
from mjx_cf.env.env import Env
from mjx_cf.grounding.parity import host_model
from mjx_cf.scenes import compile as C
from mjx_cf.scenes import gripper
from mjx_cf.scenes.registry import get_suite

tasks = get_suite("libero_cf_spatial")
key = C.merge_keys([C.bucket_key(t) for t in tasks])[0]
scene = C.build_scene(key)
env = Env(scene)
params = C.stack_params([C.task_params(scene, t, i) for i, t in enumerate(tasks)])
B, N = int(sys.argv[1]), int(sys.argv[2])
tp = jax.tree.map(lambda x: x[jnp.arange(B) % len(tasks)], params)
s = jax.jit(jax.vmap(env.reset))(tp, jax.random.split(jax.random.PRNGKey(0), B))
q = {i: np.asarray(P.rollout_fn(scene, i, B, N)(tp, s.data)) for i in ("jax", "warp")}
a = jnp.asarray(P.ACTION, jnp.float32)
dev = {"jax": [], "warp": []}
for i in range(B):
    h = host_model(scene, jax.tree.map(lambda x, i=i: np.asarray(x[i]), tp))
    d = mujoco.MjData(h)
    d.qpos[:] = np.asarray(s.data.qpos[i])
    d.ctrl[:] = np.asarray(s.data.ctrl[i])
    mujoco.mj_forward(h, d)
    for _ in range(N):
        d.ctrl[:] = np.asarray(
            gripper.action_to_ctrl(jnp.asarray(d.qpos[scene.gripper_qpos], jnp.float32), a)
        )
        for _ in range(C.SUBSTEPS):
            mujoco.mj_step(h, d)
    for k in dev:
        dev[k].append(float(np.abs(d.qpos - q[k][i]).max()))
    print(f"{i:3d} C vs jax {dev['jax'][-1]:.2e}  C vs warp {dev['warp'][-1]:.2e}")
for k, v in dev.items():
    print(f"{k}: largest {max(v):.2e}, median {np.median(v):.2e} over {B} trials")
