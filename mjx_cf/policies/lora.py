"""Functional LoRA on the dense kernels of a policy (used for the R4 VA variant).

Adapters live in their own pytree, keyed by the path of each 2-D ``kernel`` (``nnx.Linear``
weights; embeddings and norms are left alone)::

    lora = init_lora(params, rank, rng)      # {path...: {"a": f32[in, r], "b": f32[r, out]}}
    merged = merge_lora(params, lora)        # kernel + scale * a @ b, same tree as params

``b`` starts at zero, so ``merge_lora(params, init_lora(...))`` equals ``params`` exactly. The
model itself never changes: training differentiates ``loss(merge_lora(base, lora))`` w.r.t.
``lora`` only, and the merged result has the same tree structure, shapes and dtypes as the base
VLA, so it can be stacked with it for guidance.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import traverse_util

Params = Any


def _path_names(path) -> tuple[str, ...]:
    names = []
    for entry in path:
        if isinstance(entry, jax.tree_util.DictKey):
            names.append(str(entry.key))
        elif isinstance(entry, jax.tree_util.SequenceKey):
            names.append(str(entry.idx))
        elif isinstance(entry, jax.tree_util.GetAttrKey):
            if entry.name != "value":  # nnx.Param wrapper
                names.append(entry.name)
        else:
            names.append(str(entry))
    return tuple(names)


def lora_targets(params: Params) -> dict[tuple[str, ...], tuple[int, int]]:
    """Paths of the adapted kernels and their ``(in, out)`` shapes."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        names = _path_names(path)
        if names and names[-1] == "kernel" and getattr(leaf, "ndim", 0) == 2:
            out[names] = tuple(leaf.shape)
    return out


def init_lora(params: Params, rank: int, rng: jax.Array) -> dict:
    """Fresh adapters for every dense kernel of ``params``.

    Args:
      params: model params (``nnx.State`` or pure dict).
      rank: adapter rank ``r`` (>= 1).
      rng: key for ``a ~ N(0, 1 / in)``; ``b = 0``.

    Returns:
      Nested dict mirroring the kernel paths, leaves ``{"a": f32[in, r], "b": f32[r, out]}``.
    """
    if rank < 1:
        raise ValueError(f"LoRA rank must be >= 1, got {rank}")
    targets = lora_targets(params)
    if not targets:
        raise ValueError("params hold no 2-D 'kernel' leaves to adapt")
    flat = {}
    for i, (names, (fan_in, fan_out)) in enumerate(sorted(targets.items())):
        a = jax.random.normal(jax.random.fold_in(rng, i), (fan_in, rank), jnp.float32)
        flat[names + ("a",)] = a / jnp.sqrt(fan_in)
        flat[names + ("b",)] = jnp.zeros((rank, fan_out), jnp.float32)
    return traverse_util.unflatten_dict(flat)


def merge_lora(params: Params, lora: dict, scale: float = 1.0) -> Params:
    """Folds adapters into the kernels: ``W + scale * a @ b``.

    Args:
      params: base params (``nnx.State`` or pure dict).
      lora: adapters from ``init_lora`` (or trained); every adapter must match a kernel.
      scale: adapter scale.

    Returns:
      Params with exactly the tree structure, shapes and dtypes of ``params``.
    """
    flat = traverse_util.flatten_dict(lora)
    adapters = {k[:-1] for k in flat}
    targets = lora_targets(params)
    unknown = sorted(adapters - set(targets))
    if unknown:
        raise ValueError(
            f"LoRA adapters {['/'.join(k) for k in unknown[:3]]} match no kernel of the params; "
            "were they trained on a different architecture?"
        )

    def merge(path, leaf):
        names = _path_names(path)
        if names not in adapters:
            return leaf
        delta = flat[names + ("a",)] @ flat[names + ("b",)]
        if delta.shape != leaf.shape:
            raise ValueError(
                f"LoRA {'/'.join(names)}: a @ b is {delta.shape}, kernel is {leaf.shape}"
            )
        return (leaf + scale * delta).astype(leaf.dtype)

    return jax.tree_util.tree_map_with_path(merge, params)
