"""Flax NNX policies: an observation/language encoder with an L1 or a flow-matching chunk head.

Architecture (one parameter tree for VLA and VA; ``use_language=False`` only zeroes the tokens):

* tokens: ``proprio`` (Linear 7 -> d); each object (Linear over its 16 features plus its position
  relative to the end effector, x10); each instruction word (word-id embedding + stem-id
  embedding + learned word position; see ``tokenizer``); plus a learned type embedding per kind.
* key padding masks: proprio always valid, objects by ``object_mask``, words by ``word_id != 0``.
  The proprio token is always a valid key, so a null instruction and/or no objects never gives
  an empty softmax (and masked logits use a finite minimum, not -inf).
* ``num_layers`` pre-LN transformer blocks over ``[proprio, objects, words]``, a final LayerNorm,
  then multi-head attention pooling with a learned query; ``ctx = [pooled, proprio_token]``,
  ``f32[B, 2 * d_model]``.
* ``l1`` head: MLP(ctx) -> ``H * 7`` -> tanh; trained with masked L1 on the expert chunk.
* ``flow`` head (rectified flow, pi0-like): ``x_t = (1 - t) * x0 + t * x1`` with noise
  ``x0 ~ N(0, I)`` at ``t = 0`` and the expert chunk ``x1`` at ``t = 1``; the net predicts the
  velocity ``v(ctx, x_t, t) ~ x1 - x0`` (masked MSE, ``t ~ U[0, 1)``). Sampling integrates
  ``K = flow_steps`` Euler steps ``x <- x + v(x, k / K) / K`` from noise; ``apply_chunk`` clips the
  result to ``[-1, 1]``.

Functional API (split once, plain ``jax.jit``, merge inside)::

    model = make_model(config, rng)
    graphdef, params = nnx.split(model)
    chunk = jax.jit(apply_chunk, static_argnums=0)(graphdef, params, obs, tokens, rng)

``params`` may be the ``nnx.State`` from ``nnx.split`` or its ``to_pure_dict()``. A VA's params
run under a VLA's ``graphdef`` when given null tokens, with identical outputs, so guidance can
stack the two parameter sets and ``vmap`` one graphdef over them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import nnx

from mjx_cf.policies.config import ModelConfig

PROPRIO_DIM = 7
ACTION_DIM = 7
REL_POS_SCALE = 10.0  # object position relative to the end effector, in decimetres
_NEG = -1e9

Params = Any  # nnx.State or its pure dict
Obs = dict[str, jax.Array]


class Attention(nnx.Module):
    """Multi-head attention with a key padding mask."""

    def __init__(self, d_model: int, num_heads: int, *, rngs: nnx.Rngs):
        self.num_heads = num_heads
        self.query = nnx.Linear(d_model, d_model, rngs=rngs)
        self.key_value = nnx.Linear(d_model, 2 * d_model, rngs=rngs)
        self.out = nnx.Linear(d_model, d_model, rngs=rngs)

    def __call__(self, x_q: jax.Array, x_kv: jax.Array, key_mask: jax.Array) -> jax.Array:
        """``x_q f32[B, Q, d]``, ``x_kv f32[B, S, d]``, ``key_mask bool[B, S]`` -> ``f32[B, Q, d]``."""
        b, nq, d = x_q.shape
        h = self.num_heads
        q = self.query(x_q).reshape(b, nq, h, d // h)
        k, v = jnp.split(self.key_value(x_kv).reshape(b, -1, h, 2 * (d // h)), 2, axis=-1)
        logits = jnp.einsum("bqhc,bshc->bhqs", q, k) / math.sqrt(d // h)
        logits = jnp.where(key_mask[:, None, None, :], logits, _NEG)
        weights = jax.nn.softmax(logits, axis=-1)
        return self.out(jnp.einsum("bhqs,bshc->bqhc", weights, v).reshape(b, nq, d))


class MLP(nnx.Module):
    def __init__(self, sizes: list[int], *, rngs: nnx.Rngs):
        self.layers = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = jax.nn.gelu(x)
        return x


class Block(nnx.Module):
    """Pre-LN transformer block (self-attention + MLP)."""

    def __init__(self, d_model: int, num_heads: int, mlp_ratio: int, *, rngs: nnx.Rngs):
        self.norm1 = nnx.LayerNorm(d_model, rngs=rngs)
        self.attn = Attention(d_model, num_heads, rngs=rngs)
        self.norm2 = nnx.LayerNorm(d_model, rngs=rngs)
        self.mlp = MLP([d_model, mlp_ratio * d_model, d_model], rngs=rngs)

    def __call__(self, x: jax.Array, mask: jax.Array) -> jax.Array:
        y = self.norm1(x)
        x = x + self.attn(y, y, mask)
        return x + self.mlp(self.norm2(x))


class ResidualMLP(nnx.Module):
    def __init__(self, width: int, *, rngs: nnx.Rngs):
        self.norm = nnx.LayerNorm(width, rngs=rngs)
        self.mlp = MLP([width, 2 * width, width], rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return x + self.mlp(self.norm(x))


def timestep_embedding(t: jax.Array, dim: int) -> jax.Array:
    """Sinusoidal embedding of flow time. ``t f32[B]`` in [0, 1] -> ``f32[B, dim]``."""
    half = dim // 2
    freqs = jnp.exp(jnp.linspace(0.0, math.log(1000.0), half))
    angles = t[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(angles), jnp.cos(angles)], axis=-1)


class VelocityNet(nnx.Module):
    """``v(ctx, x_t, t)``: residual MLP over ``[ctx, flatten(x_t), emb(t)]``."""

    def __init__(self, config: ModelConfig, *, rngs: nnx.Rngs):
        d, chunk = config.d_model, config.horizon * ACTION_DIM
        width = 2 * d
        self.time_dim = d
        self.inp = nnx.Linear(config.context_dim + chunk + d, width, rngs=rngs)
        self.blocks = nnx.List([ResidualMLP(width, rngs=rngs) for _ in range(2)])
        self.norm = nnx.LayerNorm(width, rngs=rngs)
        self.out = nnx.Linear(width, chunk, rngs=rngs)

    def __call__(self, ctx: jax.Array, x_t: jax.Array, t: jax.Array) -> jax.Array:
        b = x_t.shape[0]
        h = jnp.concatenate(
            [ctx, x_t.reshape(b, -1), timestep_embedding(t, self.time_dim)], axis=-1
        )
        h = self.inp(h)
        for block in self.blocks:
            h = block(h)
        return self.out(self.norm(h)).reshape(x_t.shape)


class Policy(nnx.Module):
    """Observation + instruction encoder with an ``l1`` or ``flow`` chunk head (see module doc)."""

    def __init__(self, config: ModelConfig, *, rngs: nnx.Rngs):
        c, d = config, config.d_model
        self.config = config
        small = nnx.initializers.normal(0.02)
        self.proprio_embed = nnx.Linear(PROPRIO_DIM, d, rngs=rngs)
        self.object_embed = nnx.Linear(c.num_features + 3, d, rngs=rngs)
        self.word_embed = nnx.Embed(c.vocab_size, d, rngs=rngs)
        self.stem_embed = nnx.Embed(c.vocab_size, d, rngs=rngs)
        self.word_pos = nnx.Param(small(rngs.params(), (c.num_words, d)))
        self.type_embed = nnx.Param(small(rngs.params(), (3, d)))
        self.blocks = nnx.List(
            [Block(d, c.num_heads, c.mlp_ratio, rngs=rngs) for _ in range(c.num_layers)]
        )
        self.norm = nnx.LayerNorm(d, rngs=rngs)
        self.pool_query = nnx.Param(small(rngs.params(), (1, d)))
        self.pool = Attention(d, c.num_heads, rngs=rngs)
        if c.head == "l1":
            self.head = MLP([c.context_dim, 4 * d, 4 * d, c.horizon * ACTION_DIM], rngs=rngs)
        else:
            self.head = VelocityNet(c, rngs=rngs)

    def encode(self, obs: Obs, tokens: jax.Array) -> jax.Array:
        """Batched ``obs`` and ``tokens i32[B, L]`` -> context ``f32[B, 2 * d_model]``."""
        c = self.config
        proprio = obs["proprio"].astype(jnp.float32)
        objects = obs["objects"].astype(jnp.float32)
        object_mask = obs["object_mask"].astype(bool)
        b = proprio.shape[0]
        if not c.use_language:
            tokens = jnp.zeros_like(tokens)
        pairs = tokens.reshape(b, c.num_words, -1)
        word_ids, stem_ids = pairs[..., 0], pairs[..., 1]
        word_mask = word_ids != 0

        rel = (objects[..., 0:3] - proprio[:, None, 0:3]) * REL_POS_SCALE
        type_embed = self.type_embed[...]
        x_p = self.proprio_embed(proprio)[:, None] + type_embed[0]
        x_o = self.object_embed(jnp.concatenate([objects, rel], axis=-1)) + type_embed[1]
        x_w = self.word_embed(word_ids) + self.stem_embed(stem_ids) + self.word_pos[...]
        x_w = x_w + type_embed[2]
        x = jnp.concatenate([x_p, x_o, x_w], axis=1)
        mask = jnp.concatenate([jnp.ones((b, 1), bool), object_mask, word_mask], axis=1)
        for block in self.blocks:
            x = block(x, mask)
        x = self.norm(x)
        query = jnp.broadcast_to(self.pool_query[...][None], (b, 1, c.d_model))
        pooled = self.pool(query, x, mask)[:, 0]
        return jnp.concatenate([pooled, x[:, 0]], axis=-1)

    def regress(self, ctx: jax.Array) -> jax.Array:
        """L1 head: ``ctx f32[B, C]`` -> chunk ``f32[B, H, 7]`` in (-1, 1)."""
        out = jnp.tanh(self.head(ctx))
        return out.reshape(ctx.shape[0], self.config.horizon, ACTION_DIM)

    def velocity(self, ctx: jax.Array, x_t: jax.Array, t: jax.Array) -> jax.Array:
        """Flow head: ``ctx f32[B, C]``, ``x_t f32[B, H, 7]``, ``t f32[B]`` -> ``f32[B, H, 7]``."""
        return self.head(ctx, x_t, t)


def make_model(config: ModelConfig, rng: jax.Array | int) -> Policy:
    """Builds a freshly initialised policy.

    Args:
      config: the architecture.
      rng: a ``jax.random.key`` (or an int seed).

    Returns:
      The NNX module; use ``graphdef, params = nnx.split(model)`` for the functional API.
    """
    return Policy(config, rngs=nnx.Rngs(params=rng))


def abstract_params(config: ModelConfig) -> tuple[nnx.GraphDef, Params]:
    """``(graphdef, params)`` with ``jax.ShapeDtypeStruct`` leaves, without allocating weights."""
    model = nnx.eval_shape(lambda: make_model(config, jax.random.key(0)))
    return nnx.split(model)


def to_pure_dict(params: Params) -> dict:
    """Plain nested dict of arrays (``nnx.State.to_pure_dict``); dicts pass through."""
    return nnx.to_pure_dict(params) if isinstance(params, nnx.State) else params


def to_state(config: ModelConfig, pure: dict) -> nnx.State:
    """Inverse of ``to_pure_dict``: the ``nnx.State`` that ``nnx.split`` would give."""
    _, state = abstract_params(config)
    nnx.replace_by_pure_dict(state, pure)
    return state


# weights a language-free model (``use_language=False``) never reads: its tokens are zeroed, so
# of the word and stem tables only row 0 (the padding id) is looked up
LANGUAGE_TABLES = ("word_embed", "stem_embed")


def zero_unread(config: ModelConfig, pure: dict) -> tuple[dict, list[str]]:
    """Zeroes the weights that ``config``'s forward pass never reads, for smaller checkpoints.

    A language-free model (a VA: ``use_language=False``) zeroes its tokens, so rows ``1:`` of the
    word and stem embedding tables are never looked up (and under a VLA's graphdef guidance gives
    it the null instruction, all id 0); they are zero-filled, which compresses away on save, and
    every output is unchanged. A language model is returned as it is.

    Args:
      config: the architecture of ``pure``.
      pure: params as a pure dict (``to_pure_dict``).

    Returns:
      ``(params, zeroed)``: the params and the names of the zeroed slices (empty if none).
    """
    if config.use_language:
        return pure, []
    out = dict(pure)
    for name in LANGUAGE_TABLES:
        table = jnp.asarray(pure[name]["embedding"])
        out[name] = dict(pure[name], embedding=table.at[1:].set(0))
    return out, [f"{name}/embedding[1:]" for name in LANGUAGE_TABLES]


def _check_inputs(config: ModelConfig, obs: Obs, tokens: jax.Array) -> None:
    missing = {"proprio", "objects", "object_mask"} - set(obs)
    if missing:
        raise ValueError(f"obs is missing keys {sorted(missing)}; see DESIGN.md 'Observation'")
    b = obs["proprio"].shape[0] if obs["proprio"].ndim == 2 else None
    expected = {
        "proprio": (b, PROPRIO_DIM),
        "objects": (b, config.num_tokens, config.num_features),
        "object_mask": (b, config.num_tokens),
        "tokens": (b, config.max_tokens),
    }
    found = {k: tuple(obs[k].shape) for k in ("proprio", "objects", "object_mask")}
    found["tokens"] = tuple(tokens.shape)
    if found["tokens"][:-1] == (b,) and found["tokens"][-1] != config.max_tokens:
        raise ValueError(
            f"tokens: this model reads {config.max_tokens} ids per instruction, found "
            f"{found['tokens'][-1]}. Tokenize at the model's length: "
            "tokenizer.tokenize_batch(texts, config.vocab_size, config.max_tokens), or "
            "TrialBatch.tokens_for(config) as an Evaluator's tokens= (its default is the "
            "trial batch's own length)."
        )
    for key, shape in expected.items():
        if found[key] != shape:
            raise ValueError(
                f"{key}: expected batched shape {shape} (B={b}), found {found[key]}. Models take a "
                "leading batch axis; for unbatched inputs use policy_fn(graphdef) and vmap it."
            )
    if not jnp.issubdtype(tokens.dtype, jnp.integer):
        raise ValueError(f"tokens: expected an int32 array, found {tokens.dtype}")


def encode(graphdef: nnx.GraphDef, params: Params, obs: Obs, tokens: jax.Array) -> jax.Array:
    """Context of a batch. ``obs`` batched, ``tokens i32[B, L]`` -> ``f32[B, C]``, ``C = 2 * d``."""
    model = nnx.merge(graphdef, params)
    _check_inputs(model.config, obs, tokens)
    return model.encode(obs, tokens)


def velocity(
    graphdef: nnx.GraphDef, params: Params, ctx: jax.Array, x_t: jax.Array, t: jax.Array | float
) -> jax.Array:
    """Flow velocity. ``ctx f32[B, C]``, ``x_t f32[B, H, 7]``, ``t`` scalar or ``f32[B]`` -> ``f32[B, H, 7]``."""
    model = nnx.merge(graphdef, params)
    if model.config.head != "flow":
        raise ValueError(
            f"velocity() needs a flow-head model, this one has head={model.config.head!r}"
        )
    t = jnp.broadcast_to(jnp.asarray(t, jnp.float32), (x_t.shape[0],))
    return model.velocity(ctx, x_t, t)


def flow_sample(
    velocity_fn: Callable[[jax.Array, jax.Array], jax.Array], x0: jax.Array, num_steps: int
) -> jax.Array:
    """Euler integration of a velocity field from ``t = 0`` (noise) to ``t = 1`` (actions).

    Args:
      velocity_fn: ``(x_t, t) -> v`` with ``x_t`` shaped like ``x0`` and ``t`` a scalar
        ``f32[]`` (the step's start time ``k / num_steps``); guidance mixes velocities here.
      x0: the initial noise, e.g. ``f32[B, H, 7]``.
      num_steps: ``K`` (static).

    Returns:
      ``x_1`` shaped like ``x0`` (not clipped).
    """
    dt = 1.0 / num_steps

    def body(k, x):
        return x + dt * velocity_fn(x, k.astype(jnp.float32) * dt)

    return jax.lax.fori_loop(0, num_steps, body, x0)


def apply_chunk(
    graphdef: nnx.GraphDef, params: Params, obs: Obs, tokens: jax.Array, rng: jax.Array
) -> jax.Array:
    """Action chunks of a batch.

    Args:
      graphdef, params: from ``nnx.split(model)`` (params may be a pure dict).
      obs: batched observation (``proprio f32[B, 7]``, ``objects f32[B, T, F]``,
        ``object_mask bool[B, T]``).
      tokens: ``i32[B, L]``; all zeros = null instruction.
      rng: flow noise key (unused by the ``l1`` head).

    Returns:
      ``f32[B, H, 7]`` in ``[-1, 1]``.
    """
    model = nnx.merge(graphdef, params)
    config = model.config
    _check_inputs(config, obs, tokens)
    ctx = model.encode(obs, tokens)
    if config.head == "l1":
        return model.regress(ctx)
    b = ctx.shape[0]
    x0 = jax.random.normal(rng, (b, config.horizon, ACTION_DIM), jnp.float32)
    x1 = flow_sample(lambda x, t: model.velocity(ctx, x, jnp.full((b,), t)), x0, config.flow_steps)
    return jnp.clip(x1, -1.0, 1.0)


def policy_fn(graphdef: nnx.GraphDef, params: Params | None = None):
    """The unbatched policy contract of DESIGN.md.

    Args:
      graphdef: from ``nnx.split(model)``.
      params: optional; when given, checked once against ``graphdef`` (fails fast on a tree
        mismatch). The returned function still takes params explicitly, so stacked or
        swapped parameter sets flow through ``vmap`` / ``jit`` as traced values.

    Returns:
      ``fn(params, obs, tokens, rng) -> f32[H, 7]`` for one observation (``vmap`` it).
    """
    if params is not None:
        nnx.merge(graphdef, params)

    def fn(params: Params, obs: Obs, tokens: jax.Array, rng: jax.Array) -> jax.Array:
        obs_b = jax.tree.map(lambda x: x[None], obs)
        return apply_chunk(graphdef, params, obs_b, tokens[None], rng)[0]

    return fn


def loss_fn(
    graphdef: nnx.GraphDef, params: Params, batch: dict[str, jax.Array], rng: jax.Array
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Training loss of one batch.

    Args:
      graphdef, params: the model.
      batch: ``proprio, objects, object_mask, tokens`` (as in ``apply_chunk``), ``actions
        f32[B, H, 7]`` (expert chunk), ``action_mask bool[B, H]`` (False past episode end).
      rng: flow noise / time key (unused by ``l1``).

    Returns:
      ``(loss, aux)``: masked L1 (``l1``) or masked velocity MSE (``flow``); ``aux`` has
      ``l1`` = masked mean absolute error of the head's output (flow: of the velocity).
    """
    model = nnx.merge(graphdef, params)
    config = model.config
    obs = {k: batch[k] for k in ("proprio", "objects", "object_mask")}
    _check_inputs(config, obs, batch["tokens"])
    actions = batch["actions"].astype(jnp.float32)
    if actions.shape[1:] != (config.horizon, ACTION_DIM):
        raise ValueError(
            f"actions: expected (B, {config.horizon}, {ACTION_DIM}), found {actions.shape}"
        )
    weight = batch["action_mask"].astype(jnp.float32)[..., None]
    denom = jnp.maximum(weight.sum() * ACTION_DIM, 1.0)
    ctx = model.encode(obs, batch["tokens"])
    if config.head == "l1":
        err = jnp.abs(model.regress(ctx) - actions)
        loss = (err * weight).sum() / denom
        return loss, {"l1": loss}
    b = actions.shape[0]
    noise_rng, time_rng = jax.random.split(rng)
    x0 = jax.random.normal(noise_rng, actions.shape, jnp.float32)
    t = jax.random.uniform(time_rng, (b,), jnp.float32)
    x_t = (1.0 - t[:, None, None]) * x0 + t[:, None, None] * actions
    err = model.velocity(ctx, x_t, t) - (actions - x0)
    loss = (jnp.square(err) * weight).sum() / denom
    return loss, {"l1": (jnp.abs(err) * weight).sum() / denom}


def num_params(params: Params) -> int:
    """Number of scalar parameters."""
    return sum(int(x.size) for x in jax.tree.leaves(params))
