"""Warp's own implicit free-body step vs the generic implicitfast path, on the trials that diverged.

    PYTHONPATH=<warp-lang site>:. python docs/results/warp_cpu_2026-12-20/free_body_trace.py

1. The unguided CF-Spatial trials of the sweep (bundled L1 VLA, seed 7, trial 0, 60 control steps
   after the 10 no-op steps) on Warp, once with Warp's free-body step (`mjx.put_model` as is) and
   once as `env.warp_backend.put_model` builds it: the first control step at which each trial's
   physics went NaN.
2. From the old path's state two control steps before trial 14 diverged, one control step (10
   physics steps) in C MuJoCo (`grounding.parity.host_model`), Warp with the free-body step, and
   Warp without it: the bowl's angular velocity per physics step and the qpos deviation from C.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_cf.env import warp_backend as W
from mjx_cf.env.env import Env
from mjx_cf.evaluate import sweep as S
from mjx_cf.evaluate.rollout import NOOP, RolloutConfig, _expand
from mjx_cf.evaluate.runner import trial_rng
from mjx_cf.grounding.parity import host_model
from mjx_cf.scenes import compile as C

unit = S.plan(["libero_cf_spatial"], ["l1"], ["none"], [1.0], 1, 512)[0]
apply, params = S.guided_apply_for(unit, "final", "constant")
b = unit.batch
sc = b.scene
n = len(b.task_index)
cfg = RolloutConfig(max_steps=60)
tokens_all = jnp.asarray(b.tokens_for(unit.cond.config))
gidx = jnp.asarray(np.array([t.index for t in b.tasks], np.int32))


def make_env(free_body_step: bool) -> Env:
    env = Env(sc, impl="warp", warp_worlds=n)
    if free_body_step:  # Warp's model as mjx.put_model makes it
        env.__dict__["_warp"] = env._warp.__class__(
            **{**env._warp.__dict__, "model": mjx.put_model(env._warp.mj_model, impl="warp")}
        )
    return env


def trace(env: Env):
    def one(ti, trial, omega):
        task = jax.tree.map(lambda x: x[ti], b.params)
        k_reset, k_policy = jax.random.split(trial_rng(7, gidx[ti], trial))
        state = env.reset(task, k_reset)

        def query(s, key):
            prog = (s.step.astype(jnp.float32) - cfg.wait_steps) / cfg.max_steps
            return apply(params, _expand(env.observe(s)), tokens_all[ti][None], key,
                         jnp.reshape(omega, (1,)), prog[None],
                         (s.metrics.first_touched >= 0)[None])[0]  # fmt: skip

        shape = jax.eval_shape(query, state, k_policy).shape

        def body(carry, t):
            s, chunk = carry
            i = t - cfg.wait_steps
            chunk = jax.lax.cond(
                (i >= 0) & (i % cfg.replan == 0),
                lambda: query(s, jax.random.fold_in(k_policy, t)),
                lambda: chunk,
            )
            a = jnp.where(i >= 0, chunk[jnp.maximum(i, 0) % cfg.replan], jnp.asarray(NOOP))
            s2 = env.step(s, a)
            return (s2, chunk), dict(inv=s2.metrics.invalid, qpos=s2.data.qpos, qvel=s2.data.qvel,
                                     ctrl=s2.data.ctrl)  # fmt: skip

        init = (state, jnp.zeros(shape))
        return jax.lax.scan(body, init, jnp.arange(cfg.wait_steps + cfg.max_steps))[1]

    out = jax.jit(jax.vmap(one))(
        jnp.asarray(b.task_index), jnp.asarray(b.trial), jnp.asarray(b.omega)
    )
    return jax.tree.map(np.asarray, out)


runs = {}
for name, flag in (("with Warp's free-body step", True), ("without it (put_model)", False)):
    tr = trace(make_env(flag))
    runs[flag] = tr
    first = [int(np.argmax(v)) if v.any() else -1 for v in tr["inv"]]
    print(
        f"{name}: trials gone NaN {sum(f >= 0 for f in first)} / {n}; first NaN step per trial {first}"
    )

k = 14
old = runs[True]
bad = int(np.argmax(old["inv"][k])) if old["inv"][k].any() else None
if bad is None:
    raise SystemExit("trial 14 did not diverge with the free-body step on this machine")
t = bad - 2
q0, v0, c0 = old["qpos"][k, t], old["qvel"][k, t], old["ctrl"][k, t + 1]
task = jax.tree.map(lambda x: x[k], b.params)
m = host_model(sc, jax.tree.map(np.asarray, task))
d = mujoco.MjData(m)
d.qpos[:], d.qvel[:], d.ctrl[:] = q0, v0, c0
c_q, c_w = [], []
for _ in range(C.SUBSTEPS):
    mujoco.mj_step(m, d)
    c_q.append(d.qpos.copy())
    c_w.append(d.qvel.copy())
bowl = m.jnt_dofadr[m.body_jntadr[sc.slot_body[1]]] + 3  # its angular velocity dofs
jm = C.task_model(sc, task)


def warp_substeps(flag):
    wp = W.WarpPhysics.build(sc, 1)
    model = mjx.put_model(wp.mj_model, impl="warp") if flag else wp.model
    mw = model.replace(**W.task_fields(task))

    def run(_):
        jd = mjx.forward(jm, mjx.make_data(jm).replace(
            qpos=jnp.asarray(q0), qvel=jnp.asarray(v0), ctrl=jnp.asarray(c0)))  # fmt: skip
        dw = wp.from_jax(mw, jd)
        return jax.lax.scan(lambda x, _: (mjx.step(mw, x),) * 2, dw, None, length=C.SUBSTEPS)[1]

    out = jax.jit(jax.vmap(run))(jnp.zeros(1))
    return np.asarray(out.qpos[0]), np.asarray(out.qvel[0])


print(f"\ntrial 14 from the state after control step {t} (free-body step on), one control step:")
print(
    "physics step | bowl |w| C | Warp with the step | Warp without | max|dqpos| vs C: with / without"
)
res = {f: warp_substeps(f) for f in (True, False)}
for s in range(C.SUBSTEPS):
    w = [np.linalg.norm(x[s][bowl : bowl + 3]) for x in (c_w, res[True][1], res[False][1])]
    dq = [np.abs(res[f][0][s] - c_q[s]).max() for f in (True, False)]
    print(f"{s:12d} | {w[0]:9.2f} | {w[1]:18.2f} | {w[2]:12.2f} | {dq[0]:.1e} / {dq[1]:.1e}")
