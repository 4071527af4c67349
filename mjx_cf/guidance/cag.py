"""Counterfactual Action Guidance (paper Eq. 3): ``a = a_u + omega * (a_c - a_u)``.

The conditional branch ``a_c = pi(a | o, l)`` and the unconditional branch
``a_u = pi(a | o, null)`` are computed by ONE fused call: either the two inputs are stacked on
the batch axis (same parameters) or two parameter sets of one architecture are stacked on a
leading axis and the policy is ``jax.vmap``-ed over it. ``omega`` is always a traced array
(scalar or per trial), never static, so an omega sweep compiles once.

Variants (static: they decide which branches exist), paper Tab. IV naming:

=================  =========================================================================
``none``           R1, the conditional branch only (one call, omega ignored)
``tf``             R3, training-free: the same VLA with the instruction and with null tokens,
                   ``[tokens, null]`` stacked on the batch axis, one forward of 2B
``dropout``        R2, same mechanism as ``tf``; the params are a language-dropout-trained VLA
``va_lora``        R4, VLA + LoRA-finetuned VA prior; the LoRA must be merged into the base
                   weights so both parameter sets share one architecture (one pytree structure)
``va``             R5, VLA + fully finetuned VA prior: params stacked on a leading axis of 2,
                   ``jax.vmap`` over it with ``[tokens, null]``, one fused call
``language_only``  Tab. I ablation "L only": the conditional branch with every object token's
                   features zeroed (positions, yaw, size, colour, shape, articulation) and the
                   object mask kept: the analogue of a blank camera image. Positions are zeroed
                   too because the layout alone is the visual cue that vision shortcuts exploit;
                   the mask is kept so attention over objects never sees an all-masked row.
``vision_only``    Tab. I ablation "V only": the conditional branch with null tokens
=================  =========================================================================

The three single-branch variants differ only in what their policy sees (``MODALITIES``): the
guided apply takes that mask as an optional traced input (``modality``), so a sweep runs all
three on one compiled program per bucket and head.

Flow-matching heads (``head='flow'``). Both branches always share the same noise:

* ``flow_mode='final'`` (what the paper's code does): the two branches are full sampling calls
  of ``apply`` and their final chunks are mixed. The branch axis is a ``vmap`` axis with the
  rng unbatched, so the policy's noise draw (a function of rng and the per-branch shape
  ``[B, H, 7]``) is bitwise identical in both branches.
* ``flow_mode='velocity'``: classifier-free guidance on the velocity field. ``encode`` runs once
  per branch (stacked), then at each of the K Euler steps both branches' velocities are
  evaluated (stacked) at the one guided sample ``x_t`` and mixed. Sampling convention (must
  match the policy's own sampler for ``omega=1`` to reproduce ``apply``):
  ``x_0 = jax.random.normal(rng, (B, H, 7))``, ``dt = 1 / K``, ``t_k = k * dt`` for
  ``k = 0..K-1``, ``x += v * dt`` (as ``policies.model.flow_sample``).

Mixed actions may leave [-1, 1] for ``omega > 1``; with ``clip=True`` (default) the output is
clipped to the action box of DESIGN.md, which leaves in-range branch outputs untouched at
omega = 0 and 1.

Large parameter sets: ``make_guided_policy`` closes over the params (they become constants of
any ``jit`` around it). Inside a jitted evaluator prefer ``make_guided_apply`` and pass the
params pytree from ``guidance_params`` as a jit argument.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mjx_cf.guidance.schedules import (
    FLOW_TIME_SCHEDULES,
    ScheduleParams,
    check_schedule,
    schedule_omega,
)

GUIDANCE_VARIANTS: dict[str, str] = {
    "none": "R1: conditional branch only (no guidance)",
    "tf": "R3: training-free, the same VLA with and without the instruction",
    "dropout": "R2: language-dropout-trained VLA with and without the instruction",
    "va_lora": "R4: VLA + LoRA-finetuned VA prior (merged weights, same architecture)",
    "va": "R5: VLA + fully finetuned VA prior",
    "language_only": "Tab. I ablation: conditional branch, object tokens blanked (no vision)",
    "vision_only": "Tab. I ablation: conditional branch, null instruction (no language)",
}
SAME_PARAMS_VARIANTS: tuple[str, ...] = ("tf", "dropout")
PRIOR_VARIANTS: tuple[str, ...] = ("va_lora", "va")
# what a single-branch variant feeds its policy, as (instruction kept, objects' features kept):
# an f32[2] input, so the three variants can run as one compiled program with the mask traced
MODALITIES: dict[str, tuple[float, float]] = {
    "none": (1.0, 1.0),
    "language_only": (1.0, 0.0),
    "vision_only": (0.0, 1.0),
}
SINGLE_BRANCH_VARIANTS: tuple[str, ...] = tuple(MODALITIES)
HEADS: tuple[str, ...] = ("l1", "flow")
FLOW_MODES: tuple[str, ...] = ("final", "velocity")

Params = Any
Obs = dict[str, jax.Array]
ApplyFn = Callable[[Params, Obs, jax.Array, jax.Array], jax.Array]
EncodeFn = Callable[[Params, Obs, jax.Array], Any]
VelocityFn = Callable[[Params, Any, jax.Array, jax.Array], jax.Array]


def _check_name(kind: str, name: str, choices) -> str:
    if name in choices:
        return name
    close = difflib.get_close_matches(str(name), list(choices), n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ValueError(f"Unknown {kind} {name!r}.{hint} Choose one of: {', '.join(choices)}.")


def check_variant(name: str) -> str:
    """Returns ``name`` if it is a known guidance variant, else raises with a close match."""
    return _check_name("guidance variant", name, tuple(GUIDANCE_VARIANTS))


@dataclasses.dataclass(frozen=True)
class GuidanceConfig:
    """Static guidance configuration (hashable; a change recompiles).

    Attributes:
        variant: one of ``GUIDANCE_VARIANTS``.
        head: ``'l1'`` (deterministic chunk regression) or ``'flow'`` (flow matching).
        flow_mode: ``'final'`` (mix final chunks) or ``'velocity'`` (mix velocities per Euler
            step); ignored for ``head='l1'``.
        schedule: one of ``schedules.SCHEDULES``; its parameters are traced call arguments.
            Single-branch variants ignore it (and omega).
        flow_steps: K Euler steps of the velocity-mode sampler (match the policy's K).
        chunk_len: H of the action chunk for the velocity-mode sampler; ``None`` infers it from
            the output shape of ``apply_fn`` (abstractly, no extra compute).
        clip: clip the guided chunk to the action box [-1, 1].
    """

    variant: str = "tf"
    head: str = "l1"
    flow_mode: str = "final"
    schedule: str = "constant"
    flow_steps: int = 10
    chunk_len: int | None = None
    clip: bool = True

    def __post_init__(self):
        check_variant(self.variant)
        _check_name("policy head", self.head, HEADS)
        _check_name("flow mode", self.flow_mode, FLOW_MODES)
        check_schedule(self.schedule)
        if int(self.flow_steps) < 1:
            raise ValueError(f"flow_steps must be >= 1, got {self.flow_steps}.")
        if self.chunk_len is not None and int(self.chunk_len) < 1:
            raise ValueError(f"chunk_len must be >= 1 or None, got {self.chunk_len}.")
        if self.schedule in FLOW_TIME_SCHEDULES and self.two_branch and not self.mixes_velocities:
            raise ValueError(
                f"Schedule {self.schedule!r} ramps omega over flow time and only acts when "
                "velocities are mixed; use head='flow', flow_mode='velocity' and a two-branch "
                "variant, or a progress schedule ('linear', 'cosine')."
            )

    @property
    def two_branch(self) -> bool:
        """Whether the variant mixes a conditional and an unconditional branch."""
        return self.variant not in SINGLE_BRANCH_VARIANTS

    @property
    def uses_prior(self) -> bool:
        """Whether the unconditional branch has its own parameters (a VA prior)."""
        return self.variant in PRIOR_VARIANTS

    @property
    def mixes_velocities(self) -> bool:
        """Whether guidance is applied to the flow velocity at every Euler step."""
        return self.two_branch and self.head == "flow" and self.flow_mode == "velocity"


def cag_mix(a_u: jax.Array, a_c: jax.Array, omega: jax.Array) -> jax.Array:
    """Paper Eq. 3, ``a_u + omega * (a_c - a_u)``, computed as ``(1 - omega) a_u + omega a_c``.

    The two forms are equal in exact arithmetic; the second is exact at both ends in floating
    point (omega = 0 gives ``a_u`` and omega = 1 gives ``a_c`` bit for bit, where the first leaves
    one rounding of ``a_c - a_u``). A whole guided rollout at omega = 1 still differs from an
    unguided one in the last bits: the fused two-branch call is another compiled program than the
    conditional policy alone (docs/USAGE.md, the sweep).

    Args:
        a_u: f32[B, ...] unconditional branch.
        a_c: f32[B, ...] conditional branch.
        omega: f32[] or f32[B] (traced); a per-trial omega aligns with the leading axis.

    Returns:
        f32[B, ...]; exactly ``a_u`` at omega = 0 and exactly ``a_c`` at omega = 1.
    """
    omega = jnp.asarray(omega, a_u.dtype)
    omega = omega.reshape(omega.shape + (1,) * (a_u.ndim - omega.ndim))
    return (1 - omega) * a_u + omega * a_c


def null_tokens_like(tokens: jax.Array) -> jax.Array:
    """The null instruction (all-zero tokens, i32[B, L]) for a batch of tokens."""
    return jnp.zeros_like(tokens)


def blind_observation(obs: Obs) -> Obs:
    """Observation with every object token's features zeroed and the mask kept (no vision)."""
    if "objects" not in obs:
        raise KeyError(f"obs has no 'objects' entry (keys: {sorted(obs)}); see DESIGN.md.")
    return {**obs, "objects": jnp.zeros_like(obs["objects"])}


def modality_mask(variant: str) -> jax.Array:
    """The f32[2] modality mask of a single-branch variant (see ``MODALITIES``).

    Raises:
        ValueError: ``variant`` is not a single-branch variant (names the ones that are).
    """
    if variant not in MODALITIES:
        raise ValueError(
            f"{variant!r} is not a single-branch variant; a modality mask exists for "
            f"{', '.join(MODALITIES)} (two-branch variants always see both modalities)."
        )
    return jnp.asarray(MODALITIES[variant], jnp.float32)


def apply_modality(obs: Obs, tokens: jax.Array, mask: jax.Array) -> tuple[Obs, jax.Array]:
    """(obs, tokens) as a single-branch variant of ``mask`` sees them: the null instruction where
    ``mask[0] == 0``, ``blind_observation`` where ``mask[1] == 0``, the inputs unchanged
    otherwise (selected, not scaled: the kept inputs are the same bits)."""
    mask = jnp.asarray(mask, jnp.float32)
    tokens = jnp.where(mask[0] > 0, tokens, null_tokens_like(tokens))
    blind = blind_observation(obs)
    return {**obs, "objects": jnp.where(mask[1] > 0, obs["objects"], blind["objects"])}, tokens


def stack_params(params_cond: Params, params_uncond: Params) -> Params:
    """Stacks two parameter sets of one architecture on a new leading axis of size 2.

    Args:
        params_cond: the VLA's params (branch 0).
        params_uncond: the VA prior's params (branch 1), same pytree structure and shapes.

    Returns:
        A pytree like ``params_cond`` with every leaf of shape ``[2, *leaf.shape]``.

    Raises:
        ValueError: the structures, shapes or dtypes differ (names the first differing leaf).
    """
    leaves_c, tree_c = jax.tree_util.tree_flatten_with_path(params_cond)
    leaves_u, tree_u = jax.tree_util.tree_flatten_with_path(params_uncond)
    if tree_c != tree_u:
        paths_c = {jax.tree_util.keystr(p) for p, _ in leaves_c}
        paths_u = {jax.tree_util.keystr(p) for p, _ in leaves_u}
        diff = sorted(paths_c ^ paths_u)[:5]
        raise ValueError(
            "params_cond and params_uncond have different pytree structures "
            f"(leaves only in one of them: {diff or 'same leaves, different containers'}); "
            "va/va_lora need two parameter sets of one architecture (merge LoRA weights first)."
        )
    for (path, a), (_, b) in zip(leaves_c, leaves_u, strict=True):
        if jnp.shape(a) != jnp.shape(b) or jnp.result_type(a) != jnp.result_type(b):
            raise ValueError(
                f"Parameter {jax.tree_util.keystr(path)} differs between the branches: "
                f"{jnp.shape(a)} {jnp.result_type(a)} vs {jnp.shape(b)} {jnp.result_type(b)}; "
                "va/va_lora need two parameter sets of one architecture."
            )
    return jax.tree.map(lambda a, b: jnp.stack([a, b]), params_cond, params_uncond)


def guidance_params(
    config: GuidanceConfig, params_cond: Params, params_uncond: Params | None = None
) -> Params:
    """The params pytree ``make_guided_apply``'s function expects for ``config.variant``.

    Returns ``params_cond`` for single-parameter variants and the stacked pair (leading axis 2:
    conditional, unconditional) for ``va``/``va_lora``.

    Raises:
        ValueError: a prior variant without ``params_uncond``, or ``params_uncond`` given to a
            variant that does not use it.
    """
    if config.uses_prior:
        if params_uncond is None:
            raise ValueError(
                f"Guidance variant {config.variant!r} needs params_uncond (the VA prior's "
                "params); pass them, or use variant='tf' to reuse the VLA without language."
            )
        return stack_params(params_cond, params_uncond)
    if params_uncond is not None:
        raise ValueError(
            f"Guidance variant {config.variant!r} uses one parameter set; drop params_uncond "
            "or use variant='va' / 'va_lora' to pair the VLA with a VA prior."
        )
    return params_cond


def _concat2(a, b):
    return jax.tree.map(lambda x, y: jnp.concatenate([x, y], axis=0), a, b)


def _per_trial(omega: jax.Array, batch: int) -> jax.Array:
    omega = jnp.asarray(omega, jnp.float32)
    if omega.ndim > 1 or (omega.ndim == 1 and omega.shape[0] not in (1, batch)):
        raise ValueError(
            f"omega must be a scalar or f32[B] with B={batch}; got shape {omega.shape}. "
            "vmap the guided policy for other layouts."
        )
    return jnp.broadcast_to(omega, (batch,))


def make_guided_apply(
    apply_fn: ApplyFn,
    config: GuidanceConfig,
    encode_fn: EncodeFn | None = None,
    velocity_fn: VelocityFn | None = None,
) -> Callable[..., jax.Array]:
    """Builds the guided policy as a pure function of its params.

    Args:
        apply_fn: batched policy ``apply(params, obs, tokens, rng) -> f32[B, H, 7]``.
        config: static ``GuidanceConfig``.
        encode_fn: flow policies, ``encode(params, obs, tokens) -> ctx`` (leading axis B);
            required for ``flow_mode='velocity'``.
        velocity_fn: flow policies, ``velocity(params, ctx, x_t, t) -> f32[B, H, 7]``,
            ``t: f32[B]``; required for ``flow_mode='velocity'``.

    Returns:
        ``guided_apply(params, obs, tokens, rng, omega, progress=None, touched=None,
        schedule_params=None, modality=None) -> f32[B, H, 7]`` where ``params`` comes from
        ``guidance_params``; ``obs`` is the batched observation dict, ``tokens`` i32[B, L],
        ``omega`` f32[] or f32[B], ``progress`` f32[B] episode progress in [0, 1],
        ``touched`` bool[B] first-contact latch, ``schedule_params`` a ``ScheduleParams``;
        ``modality`` (single-branch variants only) an f32[2] mask that replaces the variant's
        own (``modality_mask``), so one compiled program runs none / vision_only /
        language_only. Every argument is traced.

    Raises:
        ValueError: velocity mixing requested without ``encode_fn`` / ``velocity_fn``.
    """
    if config.mixes_velocities and (encode_fn is None or velocity_fn is None):
        raise ValueError(
            "flow_mode='velocity' mixes velocities at every Euler step and needs the policy's "
            "encode_fn and velocity_fn; pass both, or use flow_mode='final'."
        )
    variant = config.variant
    same_params = variant in SAME_PARAMS_VARIANTS

    def two_branches(params, obs, tokens, null, rng):
        """(a_c, a_u), each f32[B, H, 7], from one fused call."""
        batch = tokens.shape[0]
        if same_params and config.head == "l1":
            # One forward of 2B: rows [0, B) conditional, [B, 2B) unconditional.
            a = apply_fn(params, _concat2(obs, obs), jnp.concatenate([tokens, null]), rng)
            return a[:batch], a[batch:]
        # Branch axis as a vmap axis; rng unbatched -> identical noise in both branches.
        params_axis = None if same_params else 0
        a = jax.vmap(apply_fn, in_axes=(params_axis, None, 0, None))(
            params, obs, jnp.stack([tokens, null]), rng
        )
        return a[0], a[1]

    def chunk_shape(params, obs, tokens, rng):
        if config.chunk_len is not None:
            return (tokens.shape[0], int(config.chunk_len), 7)

        def cond_apply(p, o, t, r):
            return apply_fn(p if same_params else jax.tree.map(lambda x: x[0], p), o, t, r)

        return tuple(jax.eval_shape(cond_apply, params, obs, tokens, rng).shape)

    def velocity_guided(params, obs, tokens, null, rng, omega_at):
        batch = tokens.shape[0]
        num_steps = int(config.flow_steps)
        x0 = jax.random.normal(rng, chunk_shape(params, obs, tokens, rng), jnp.float32)
        if same_params:
            ctx = encode_fn(params, _concat2(obs, obs), jnp.concatenate([tokens, null]))

            def branch_velocities(x, t):
                v = velocity_fn(params, ctx, jnp.concatenate([x, x]), jnp.concatenate([t, t]))
                return v[:batch], v[batch:]
        else:
            ctx = jax.vmap(encode_fn, in_axes=(0, None, 0))(params, obs, jnp.stack([tokens, null]))

            def branch_velocities(x, t):
                v = jax.vmap(velocity_fn, in_axes=(0, 0, None, None))(params, ctx, x, t)
                return v[0], v[1]

        dt = 1.0 / num_steps

        def euler_step(x, k):
            t = jnp.full((batch,), k * dt, jnp.float32)
            v_c, v_u = branch_velocities(x, t)
            return x + cag_mix(v_u, v_c, omega_at(t)) * dt, None

        x, _ = jax.lax.scan(euler_step, x0, jnp.arange(num_steps, dtype=jnp.float32))
        return x

    def guided_apply(
        params: Params,
        obs: Obs,
        tokens: jax.Array,
        rng: jax.Array,
        omega: jax.Array,
        progress: jax.Array | None = None,
        touched: jax.Array | None = None,
        schedule_params: ScheduleParams | None = None,
        modality: jax.Array | None = None,
    ) -> jax.Array:
        batch = tokens.shape[0]
        null = null_tokens_like(tokens)
        if not config.two_branch:
            mask = modality_mask(variant) if modality is None else modality
            a = apply_fn(params, *apply_modality(obs, tokens, mask), rng)
        elif modality is not None:
            raise ValueError(
                f"modality masks apply to single-branch variants ({', '.join(MODALITIES)}); "
                f"{variant!r} mixes two branches: drop modality."
            )
        else:

            def omega_at(flow_time=None):
                w = schedule_omega(
                    config.schedule,
                    omega,
                    progress=progress,
                    touched=touched,
                    flow_time=flow_time,
                    params=schedule_params,
                )
                return _per_trial(w, batch)

            if config.mixes_velocities:
                a = velocity_guided(params, obs, tokens, null, rng, omega_at)
            else:
                a_c, a_u = two_branches(params, obs, tokens, null, rng)
                a = cag_mix(a_u, a_c, omega_at())
        if config.clip:
            a = jnp.clip(a, -1.0, 1.0)
        return a

    return guided_apply


def make_guided_policy(
    apply_fn: ApplyFn,
    config: GuidanceConfig,
    params_cond: Params,
    params_uncond: Params | None = None,
    encode_fn: EncodeFn | None = None,
    velocity_fn: VelocityFn | None = None,
) -> Callable[..., jax.Array]:
    """Guided policy with its params bound.

    Args:
        apply_fn: batched ``apply(params, obs, tokens, rng) -> f32[B, H, 7]``.
        config: static ``GuidanceConfig``.
        params_cond: the (conditional) VLA's params.
        params_uncond: the VA prior's params for ``va``/``va_lora``, else ``None``.
        encode_fn: see ``make_guided_apply``.
        velocity_fn: see ``make_guided_apply``.

    Returns:
        ``fn(obs, tokens, rng, omega, progress=None, touched=None, schedule_params=None)
        -> f32[B, H, 7]``, all arguments traced (see ``make_guided_apply``).
    """
    params = guidance_params(config, params_cond, params_uncond)
    guided_apply = make_guided_apply(apply_fn, config, encode_fn, velocity_fn)
    return functools.partial(guided_apply, params)
