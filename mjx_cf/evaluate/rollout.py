"""One unbatched rollout of a trial with a policy in the loop; `vmap` it once over trials.

A trial is (task params, instruction tokens, rng, omega). The rollout runs LIBERO-CF's protocol:
`wait_steps` no-op steps (objects settle), then the policy is queried every `replan` steps for an
action chunk f32[H, 7] of which the first `replan` actions are executed, for `max_steps` control
steps in all; the env's done mask freezes the metrics once a faithful or biased goal holds.

Static: env (bucket), max_steps (the longest horizon of the batch), wait_steps, replan. Traced:
everything a trial carries — including its own horizon (`horizon <= max_steps`: past it the
trial counts as done, so its metrics freeze; tasks of one bucket with different LIBERO horizons
share one program) — and the policy parameters (an argument: new checkpoints never recompile).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from mjx_cf.env.env import Env, Metrics, State

NOOP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)

# guided_apply(params, obs[B], tokens[B], rng, omega[B], progress[B], touched[B]) -> f32[B, H, 7]
GuidedApply = Callable[..., jax.Array]


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """Static protocol settings (a change recompiles)."""

    max_steps: int = 220
    wait_steps: int = 10  # LIBERO-CF's reference evaluation waits 10 no-op steps
    replan: int = 4  # actions executed per chunk before the policy is queried again


def _expand(tree):
    return jax.tree.map(lambda x: x[None], tree)


def make_rollout(
    env: Env,
    guided_apply: GuidedApply,
    cfg: RolloutConfig,
    axis_name: str | None = None,
    record: Callable[[State, jax.Array], object] | None = None,
):
    """Returns `rollout(params, task, tokens, rng, omega, horizon) -> (Metrics, i32 steps)` for
    one trial (`steps`: the control steps simulated, wait steps included); with `record`, a third
    output stacks `record(state, action)` over every control step (the state the action is applied
    to: what `tools/trace_trial.py` prints).

    One loop over the `wait_steps + max_steps` control steps holds the only copy of `env.step`
    in the program; the policy is queried under a `lax.cond` whose predicate depends on the step
    index alone (not on the trial), so under `vmap` it stays a real branch: the policy runs once
    every `replan` steps for the whole batch, as one fused call.

    Without `axis_name` the loop is a `lax.scan` over all the steps. With it (the name of the
    `vmap` axis over trials), the loop is a `lax.while_loop` that stops once no trial of the
    batch is active (each is done, or past its own horizon): a done trial's metrics are frozen,
    so they equal the full scan's, at fewer simulated steps when a batch's horizons fall short
    of `max_steps` (a bucket's tasks of a shorter LIBERO horizon) or every trial reaches a goal.
    The predicate is reduced over the batch (`psum`), so it stays unbatched and so does the
    step index.

    Args:
      env: the bucket's Env (static).
      guided_apply: a batched policy of the guidance contract (see `guidance.cag.make_guided_apply`);
        called here with a batch of one, so `vmap(rollout)` turns it into one fused call per query
        for the whole batch of trials.
      cfg: protocol settings.
      axis_name: the trials' `vmap` axis name, for the early-exit loop; None: the full scan.
      record: a pytree of per-step values from (state, action), full scan only.
    """
    if record is not None and axis_name is not None:
        raise ValueError("record needs the full scan (axis_name=None): the early exit has no trace")
    total = cfg.wait_steps + cfg.max_steps
    noop = jnp.asarray(NOOP, jnp.float32)

    def query(params, state: State, tokens, key, omega):
        obs = env.observe(state)
        progress = (state.step.astype(jnp.float32) - cfg.wait_steps) / cfg.max_steps
        touched = state.metrics.first_touched >= 0
        return guided_apply(
            params,
            _expand(obs),
            tokens[None],
            key,
            jnp.reshape(omega, (1,)),
            progress[None],
            touched[None],
        )[0]

    def rollout(params, task, tokens, rng, omega, horizon=None):
        horizon = cfg.max_steps if horizon is None else horizon
        k_reset, k_policy = jax.random.split(rng)
        state = env.reset(task, k_reset)
        shape = jax.eval_shape(query, params, state, tokens, k_policy, omega).shape
        if shape[0] < cfg.replan:
            raise ValueError(
                f"policy chunk length {shape[0]} < replan {cfg.replan}; lower --replan"
            )

        def body(carry, t):
            s, chunk = carry
            i = t - cfg.wait_steps
            ask = (i >= 0) & (i % cfg.replan == 0)
            chunk = jax.lax.cond(
                ask,
                lambda: query(params, s, tokens, jax.random.fold_in(k_policy, t), omega),
                lambda: chunk,
            )
            a = jnp.where(i >= 0, chunk[jnp.maximum(i, 0) % cfg.replan], noop)
            s = s.replace(done=s.done | (i >= horizon))  # past its own horizon: metrics frozen
            return (env.step(s, a), chunk), (record(s, a) if record else None)

        init = (state, jnp.zeros(shape, jnp.float32))
        if axis_name is None:
            (state, _), trace = jax.lax.scan(body, init, jnp.arange(total))
            out = state.metrics, jnp.int32(total)
            return (*out, trace) if record else out

        def running(carry):
            s, _, t = carry
            active = ~s.done & (t - cfg.wait_steps < horizon)
            return (t < total) & (jax.lax.psum(active.astype(jnp.int32), axis_name) > 0)

        def step(carry):
            s, chunk, t = carry
            (s, chunk), _ = body((s, chunk), t)
            return s, chunk, t + 1

        state, _, steps = jax.lax.while_loop(running, step, (*init, jnp.int32(0)))
        return state.metrics, steps

    return rollout


def make_expert_rollout(env: Env, cfg: RolloutConfig, row: int = 0):
    """`rollout(task, rng) -> Metrics` with the scripted expert in the loop (replans every step).

    `row` = 1 makes the expert execute the biased (training) task: the metric's own check.
    """
    from mjx_cf.expert.expert import expert_action

    def rollout(task, rng, horizon=None) -> Metrics:
        horizon = cfg.max_steps if horizon is None else horizon
        state = env.reset(task, rng)
        if cfg.wait_steps:
            noop = jnp.tile(jnp.asarray(NOOP, jnp.float32), (cfg.wait_steps, 1))
            state, _ = jax.lax.scan(lambda s, a: (env.step(s, a), None), state, noop)

        def body(s, i):
            s = s.replace(done=s.done | (i >= horizon))
            return env.step(s, expert_action(env, s, row)), None

        state, _ = jax.lax.scan(body, state, jnp.arange(cfg.max_steps))
        return state.metrics

    return rollout
