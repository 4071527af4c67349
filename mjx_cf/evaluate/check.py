"""`python -m mjx_cf.scenes check SUITE`: the scripted expert on every task, batched, plus the
touch-flag agreement of the MJX contact accessor with C MuJoCo along the expert's trajectories."""

from __future__ import annotations

import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env import warp_backend
from mjx_cf.env.env import Env
from mjx_cf.evaluate.rollout import NOOP, RolloutConfig
from mjx_cf.evaluate.runner import group_by_bucket, trial_rng
from mjx_cf.expert.expert import expert_action
from mjx_cf.grounding.parity import touch_agreement
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes.registry import TaskSpec

EXPERT_TARGET = 0.9


def expert_trajectories(
    scene,
    tasks: Sequence[TaskSpec],
    trials: int,
    seed: int,
    snapshot_every: int,
    wait_steps: int = 10,
    impl: str = "jax",
):
    """Runs the expert on every task x trial; returns (metrics, qpos, qvel snapshots, task index)."""
    env = Env(scene, impl=impl, warp_worlds=len(tasks) * trials)
    params = sc_compile.stack_params(
        [sc_compile.task_params(scene, t, i) for i, t in enumerate(tasks)]
    )
    max_steps = max(t.max_steps for t in tasks)
    n_snap = max_steps // snapshot_every

    def one(ti, trial):
        task = jax.tree.map(lambda x: x[ti], params)
        s = env.reset(task, trial_rng(seed, jnp.asarray([t.index for t in tasks])[ti], trial))
        noop = jnp.tile(jnp.asarray(NOOP, jnp.float32), (wait_steps, 1))
        s, _ = jax.lax.scan(lambda s, a: (env.step(s, a), None), s, noop)

        def block(s, _):
            s, _ = jax.lax.scan(
                lambda s, _: (env.step(s, expert_action(env, s, 0)), None),
                s,
                None,
                length=snapshot_every,
            )
            return s, (s.data.qpos, s.data.qvel)

        s, (qp, qv) = jax.lax.scan(block, s, None, length=n_snap)
        return s.metrics, qp, qv

    ti = np.repeat(np.arange(len(tasks), dtype=np.int32), trials)
    tr = np.tile(np.arange(trials, dtype=np.int32), len(tasks))
    with warp_backend.gc_paused(env.impl):
        metrics, qp, qv = jax.device_get(jax.jit(jax.vmap(one))(jnp.asarray(ti), jnp.asarray(tr)))
    return metrics, qp, qv, ti, params


def check_tasks(
    tasks: Sequence[TaskSpec],
    trials: int = 8,
    seed: int = 0,
    parity_states: int = 200,
    impl: str = "jax",
) -> int:
    """Prints per-task expert success/grounding and the C MuJoCo touch agreement; exit code 0 if every
    task reaches EXPERT_TARGET success. `impl` is the env's physics ("jax" or "warp"); the touch
    agreement is always the JAX accessor's, on the states of those trajectories."""
    worst = 1.0
    print(
        f"expert check: {len(tasks)} tasks x {trials} trials (seed {seed}, device "
        f"{jax.devices()[0].platform}, physics {impl})"
    )
    for key, group in group_by_bucket(tasks):
        t0 = time.time()
        scene = sc_compile.build_scene(key)
        metrics, qp, qv, ti, params = expert_trajectories(
            scene, group, trials, seed, snapshot_every=5, impl=impl
        )
        dt = time.time() - t0
        print(f"\nbucket {key.name}: {len(group)} tasks, {dt:.1f} s (incl. compile)")
        print(
            f"{'suite':26s} {'#':>3s} {'success':>8s} {'f.ground':>8s} {'b.ground':>8s} {'b.succ':>7s}  instruction"
        )
        for i, t in enumerate(group):
            sel = ti == i
            fs = metrics.faithful_success[sel].mean()
            worst = min(worst, fs)
            print(
                f"{t.suite:26s} {t.index:3d} {fs:8.2f} {metrics.faithful_grounding[sel].mean():8.2f} "
                f"{metrics.biased_grounding[sel].mean():8.2f} {metrics.biased_success[sel].mean():7.2f}  {t.instruction}"
            )
        # parity on a sample of the recorded states
        rng = np.random.default_rng(seed)
        n_traj, n_snap = qp.shape[:2]
        pick = rng.choice(n_traj * n_snap, size=min(parity_states, n_traj * n_snap), replace=False)
        traj, snap = np.divmod(pick, n_snap)
        rows = ti[traj]
        task_of = jax.tree.map(lambda x, rows=rows: np.asarray(x)[rows], params)
        ag = touch_agreement(scene, task_of, qp[traj, snap], qv[traj, snap])
        print(
            f"touch flags vs C MuJoCo: {ag.agree}/{ag.states} states agree ({100 * ag.rate:.2f}%), "
            f"{ag.flag_agree}/{ag.flags} flags; touches MJX {ag.mjx_touches} / C {ag.c_touches}"
        )
    ok = worst >= EXPERT_TARGET
    print(
        f"\nworst task success {worst:.2f} ({'ok' if ok else 'BELOW'} the {EXPERT_TARGET:.0%} target)"
    )
    return 0 if ok else 1


__all__ = ["check_tasks", "RolloutConfig"]
