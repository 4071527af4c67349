"""How many Warp kernel launches one `mjx.step` on MuJoCo Warp makes (CF-Spatial bucket, 2 trials).

Without a CUDA graph (graph mode "none", mjx_cf's GPU default) each of them is a Python-side
`wp.launch` per physics step; with one (MJX's "warp" mode) they are replayed from the graph.
Counted on the CPU, where the FFI callback runs the same Python launch sequence:
    PYTHONPATH=/path/to/warp-lang:. python docs/results/warp_cpu_2026-12-20/launch_count.py
"""

import jax
import jax.numpy as jnp
import warp as wp
from mujoco import mjx

from mjx_cf.env import warp_backend as W
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

tasks = get_suite("libero_cf_spatial")
scene = C.build_scene(C.merge_keys([C.bucket_key(t) for t in tasks])[0])
physics = W.WarpPhysics.build(scene, 2)
counts = {"launch": 0, "launch_tiled": 0}


def counting(name):
    inner = getattr(wp, name)

    def f(*a, **k):
        counts[name] += 1
        return inner(*a, **k)

    return f


for name in counts:  # MuJoCo Warp calls them as wp.<name>
    setattr(wp, name, counting(name))


def run(q):
    d = mjx.make_data(physics.mj_model, impl="warp", naconmax=2 * 220, njmax=1100)
    return mjx.step(physics.model, d.replace(qpos=q)).qpos


q = jnp.tile(jnp.asarray(scene.mj_model.qpos0)[None], (2, 1))
f = jax.jit(jax.vmap(run))
f(q).block_until_ready()
for name in counts:
    counts[name] = 0
f(q).block_until_ready()
print(f"one mjx.step on Warp, bucket {scene.key.name}: {counts}")
