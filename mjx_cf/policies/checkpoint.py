"""Orbax checkpoints of policies and training runs.

A run directory holds::

    config.json                 run config + dataset summary (human-readable copy)
    metrics.jsonl               one JSON object per log / eval event
    checkpoints/<step>/         an orbax CheckpointManager step with items
        policy/                 {"params", "ema_params"}: pure dicts of the model's tree
                                (LoRA runs: adapters already merged into the base kernels)
        train/                  {"step", "opt_state"} (+ {"lora", "ema_lora", "base"} for LoRA);
                                absent in an exported policy
        metadata/               JSON: {"format_version", "run": RunConfig, "data", "init", "step"}
                                (+ "stored_dtype" in an exported policy stored at lower precision)

Restores go against an abstract target rebuilt from the stored config; every array's path,
shape and dtype is checked first (orbax itself would silently accept a wrong shape), so a
corrupt, truncated or mismatched checkpoint raises ``CheckpointError`` saying what was expected
and what was found.
"""

from __future__ import annotations

import json
import os
import shutil
import zlib
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp
from flax import nnx

from mjx_cf.policies import config as config_lib
from mjx_cf.policies import model as model_lib
from mjx_cf.policies.config import ModelConfig, RunConfig

FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoints"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
ITEMS = ("policy", "train", "metadata")
# dtypes an exported policy may store its floating-point weights in; they load as float32
STORED_DTYPES = ("float32", "float16", "bfloat16")


class CheckpointError(RuntimeError):
    """A missing, corrupt or mismatched checkpoint / run directory."""


def _handlers() -> dict[str, ocp.CheckpointHandler]:
    return {
        "policy": ocp.StandardCheckpointHandler(),
        "train": ocp.StandardCheckpointHandler(),
        "metadata": ocp.JsonCheckpointHandler(),
    }


def make_manager(
    root: str | os.PathLike, *, max_to_keep: int | None = None
) -> ocp.CheckpointManager:
    """A synchronous CheckpointManager over ``root`` (a ``checkpoints/`` directory)."""
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
    )
    return ocp.CheckpointManager(Path(root).absolute(), options=options, item_handlers=_handlers())


def resolve(path: str | os.PathLike, step: int | None = None) -> tuple[Path, int]:
    """Finds the checkpoint root and step for a run dir, a ``checkpoints/`` dir or a step dir.

    Returns:
      ``(root, step)``: the latest step unless ``step`` is given (or the path is a step dir).
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}: the path does not exist")
    if (path / CHECKPOINT_DIR).is_dir():
        root = path / CHECKPOINT_DIR
    elif path.name.isdigit() and (path / "metadata").exists():
        root, step = path.parent, int(path.name) if step is None else step
    else:
        root = path
    steps = sorted(int(p.name) for p in root.iterdir() if p.is_dir() and p.name.isdigit())
    if not steps:
        raise CheckpointError(
            f"no checkpoint steps under {root} (expected {root}/<step>/{{policy,metadata}}; "
            f"is {path} a run directory written by mjx_cf.train?)"
        )
    if step is None:
        step = steps[-1]
    elif step not in steps:
        raise CheckpointError(f"step {step} not found under {root}; available steps: {steps}")
    missing = [i for i in ("policy", "metadata") if not (root / str(step) / i).is_dir()]
    if missing:
        raise CheckpointError(
            f"checkpoint {root / str(step)} is incomplete: items {missing} are missing "
            f"(expected {list(ITEMS)}, found {sorted(p.name for p in (root / str(step)).iterdir())})"
        )
    return root, step


def _key_name(entry) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(entry, attr):
            return str(getattr(entry, attr))
    return str(entry)


def _flat_specs(tree) -> dict[str, tuple[tuple[int, ...], str]]:
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        out["/".join(_key_name(e) for e in path)] = (tuple(leaf.shape), str(np.dtype(leaf.dtype)))
    return out


def check_tree(found_tree, expected_tree, what: str) -> None:
    """Raises ``CheckpointError`` unless both trees have the same leaf paths, shapes and dtypes."""
    found, expected = _flat_specs(found_tree), _flat_specs(expected_tree)
    problems = []
    for key in sorted(expected.keys() - found.keys())[:5]:
        problems.append(f"missing {key} (expected {expected[key][0]} {expected[key][1]})")
    for key in sorted(found.keys() - expected.keys())[:5]:
        problems.append(f"unexpected {key} {found[key][0]} {found[key][1]}")
    for key in sorted(expected.keys() & found.keys()):
        if expected[key] != found[key] and len(problems) < 10:
            problems.append(
                f"{key}: expected {expected[key][0]} {expected[key][1]}, found {found[key][0]} {found[key][1]}"
            )
    if problems:
        raise CheckpointError(
            f"{what} does not match its config ({len(expected)} arrays expected, {len(found)} "
            "found): " + "; ".join(problems)
        )


def read_metadata(path: str | os.PathLike, step: int | None = None) -> tuple[Path, int, dict]:
    """``(root, step, metadata dict)`` of a checkpoint (latest step by default)."""
    root, step = resolve(path, step)
    file = root / str(step) / "metadata" / "metadata"
    try:
        metadata = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"cannot read checkpoint metadata {file}: {e}") from None
    for key in ("format_version", "run", "step"):
        if key not in metadata:
            raise CheckpointError(
                f"checkpoint metadata {file} lacks {key!r}; found keys {sorted(metadata)}"
            )
    if metadata["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {root / str(step)} has format_version {metadata['format_version']}, "
            f"this code reads {FORMAT_VERSION}"
        )
    return root, step, metadata


def run_config_of(metadata: dict) -> RunConfig:
    """The ``RunConfig`` stored in checkpoint metadata."""
    try:
        return config_lib.run_config_from_dict(metadata["run"])
    except (config_lib.ConfigError, TypeError) as e:
        raise CheckpointError(f"checkpoint config is invalid: {e}") from None


def stored_tree(root: Path, step: int, item: str):
    """The stored array metadata tree (shapes, dtypes) of one item, without reading arrays."""
    manager = make_manager(root)
    try:
        meta = manager.item_metadata(step)[item]
    except Exception as e:  # orbax raises assorted types for unreadable metadata
        raise CheckpointError(
            f"cannot read item {item!r} of checkpoint {root / str(step)}: {e}"
        ) from e
    finally:
        manager.close()
    if meta is None:
        raise CheckpointError(f"checkpoint {root / str(step)} has no readable {item!r} item")
    return getattr(meta, "tree", meta)


def restore_items(root: Path, step: int, targets: dict[str, Any]) -> dict[str, Any]:
    """Restores the named items against abstract targets after checking paths/shapes/dtypes.

    Args:
      root: the ``checkpoints/`` directory.
      step: the step.
      targets: item name -> pytree of ``jax.ShapeDtypeStruct``.

    Returns:
      item name -> pytree of ``jax.Array`` with the target's structure.
    """
    for item, target in targets.items():
        if not (root / str(step) / item).is_dir():
            raise CheckpointError(
                f"checkpoint {root / str(step)} has no {item!r} item (found "
                f"{sorted(p.name for p in (root / str(step)).iterdir())}); "
                + (
                    "it may be an exported policy, which cannot be resumed"
                    if item == "train"
                    else ""
                )
            )
        check_tree(
            stored_tree(root, step, item), target, f"checkpoint item {item!r} at {root / str(step)}"
        )
    manager = make_manager(root)
    try:
        restored = manager.restore(
            step,
            args=ocp.args.Composite(**{k: ocp.args.StandardRestore(v) for k, v in targets.items()}),
        )
    except Exception as e:  # corrupt array data surfaces as various orbax / tensorstore errors
        raise CheckpointError(f"checkpoint {root / str(step)} is corrupt or unreadable: {e}") from e
    finally:
        manager.close()
    expected = read_metadata(root, step)[2].get("checksums", {})
    for item in targets:
        found = checksum(restored[item])
        if item in expected and expected[item] != found:
            raise CheckpointError(
                f"checkpoint item {item!r} at {root / str(step)} is corrupt: checksum {found}, "
                f"expected {expected[item]} (recorded when it was saved)"
            )
    return {k: jax.tree.map(jax.numpy.asarray, restored[k]) for k in targets}


def checksum(tree) -> str:
    """CRC32 over every leaf's path, shape, dtype and bytes (orbax itself keeps no checksums)."""
    crc = 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        arr = np.ascontiguousarray(np.asarray(leaf))
        name = "/".join(_key_name(e) for e in path)
        crc = zlib.crc32(f"{name}:{arr.shape}:{arr.dtype};".encode(), crc)
        crc = zlib.crc32(arr.tobytes(), crc)
    return f"{crc:08x}"


def save_items(
    manager: ocp.CheckpointManager, step: int, items: dict[str, Any], metadata: dict
) -> None:
    """Writes one checkpoint step with per-item checksums in its metadata.

    Arrays are copied to host first, so buffers donated by the next train step are safe.
    """
    host = {k: jax.device_get(v) for k, v in items.items()}
    metadata = dict(metadata, checksums={k: checksum(v) for k, v in host.items()})
    args = {k: ocp.args.StandardSave(v) for k, v in host.items()}
    manager.save(
        step, args=ocp.args.Composite(metadata=ocp.args.JsonSave(metadata), **args), force=True
    )
    manager.wait_until_finished()


def load_policy(
    path: str | os.PathLike, *, use_ema: bool = True, step: int | None = None
) -> tuple[ModelConfig, nnx.GraphDef, nnx.State]:
    """Rebuilds a policy from a checkpoint.

    Args:
      path: a run dir, its ``checkpoints/`` dir, a step dir or an exported policy dir.
      use_ema: load the EMA weights (default) instead of the raw ones.
      step: a specific step (default: latest).

    Returns:
      ``(model_config, graphdef, params)`` with ``params`` an ``nnx.State`` shaped like
      ``nnx.split(make_model(model_config, rng))[1]``.
    """
    root, step, metadata = read_metadata(path, step)
    model_config = run_config_of(metadata).model
    graphdef, abstract = model_lib.abstract_params(model_config)
    key = "ema_params" if use_ema else "params"
    stored = stored_tree(root, step, "policy")
    if isinstance(stored, dict) and key not in stored:
        raise CheckpointError(
            f"checkpoint {root / str(step)} holds policy weights {sorted(stored)}, not {key!r}"
            + ("; exported policies keep only EMA weights (use_ema=True)" if not use_ema else "")
        )
    pure = model_lib.to_pure_dict(abstract)
    stored_dtype = metadata.get("stored_dtype", "float32")
    if stored_dtype not in STORED_DTYPES:
        raise CheckpointError(
            f"checkpoint {root / str(step)} records stored_dtype {stored_dtype!r}; this code reads "
            f"{list(STORED_DTYPES)}"
        )
    as_stored = jax.tree.map(lambda a: _cast_spec(a, stored_dtype), pure)
    target = {k: as_stored for k in (stored if isinstance(stored, dict) else [key])}
    restored = restore_items(root, step, {"policy": target})["policy"][key]
    restored = jax.tree.map(lambda x, a: x.astype(a.dtype), restored, pure)
    return model_config, graphdef, model_lib.to_state(model_config, restored)


def _cast_spec(spec: jax.ShapeDtypeStruct, dtype: str) -> jax.ShapeDtypeStruct:
    """``spec`` with ``dtype`` if it is a floating-point array (integer leaves keep theirs)."""
    if not np.issubdtype(spec.dtype, np.floating):
        return spec
    return jax.ShapeDtypeStruct(spec.shape, jax.numpy.dtype(dtype))


def export_policy(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    step: int | None = None,
    overwrite: bool = False,
    dtype: str = "float32",
) -> Path:
    """Writes a small policy-only checkpoint (EMA weights + metadata, no optimizer state).

    Args:
      dtype: the dtype its floating-point weights are stored in (`STORED_DTYPES`): ``float16``
        halves the size; the weights load as float32 (rounded to float16's 11-bit mantissa).

    The result loads with ``load_policy(dst)`` and is what ``mjx_cf/checkpoints/`` ships.
    """
    if dtype not in STORED_DTYPES:
        raise CheckpointError(
            f"cannot export in dtype {dtype!r}: choose one of {list(STORED_DTYPES)}"
        )
    root, step, metadata = read_metadata(src, step)
    _, _, params = load_policy(src, step=step)
    pure = jax.tree.map(
        lambda x: x.astype(dtype) if np.issubdtype(x.dtype, np.floating) else x,
        model_lib.to_pure_dict(params),
    )
    dst = Path(dst)
    if dst.exists():
        if not overwrite:
            raise CheckpointError(f"{dst} exists; pass overwrite=True to replace it")
        shutil.rmtree(dst)
    metadata = dict(metadata, exported_from=str(root / str(step)))
    metadata.pop("stored_dtype", None)
    if dtype != "float32":
        metadata["stored_dtype"] = dtype
    manager = make_manager(dst / CHECKPOINT_DIR, max_to_keep=1)
    save_items(manager, step, {"policy": {"ema_params": pure}}, metadata)
    manager.close()
    (dst / CONFIG_FILE).write_text(json.dumps(metadata, indent=2, sort_keys=True))
    return dst


def prepare_run_dir(run_dir: str | os.PathLike, *, resume: bool, overwrite: bool) -> Path:
    """Checks (and with ``overwrite`` clears) a run directory.

    Raises:
      CheckpointError: a non-empty dir without ``resume``/``overwrite``; ``overwrite`` on a dir
        that is not an mjx_cf run; ``resume`` with nothing to resume.
    """
    run_dir = Path(run_dir)
    if resume and overwrite:
        raise CheckpointError("pass either --resume or --overwrite, not both")
    nonempty = run_dir.is_dir() and any(run_dir.iterdir())
    if resume:
        try:
            resolve(run_dir)
        except CheckpointError as e:
            raise CheckpointError(f"--resume: nothing to resume in {run_dir}: {e}") from None
        return run_dir
    if nonempty:
        if not overwrite:
            raise CheckpointError(
                f"run dir {run_dir} is not empty; pass --overwrite to replace it or --resume to continue it"
            )
        if not ((run_dir / CONFIG_FILE).is_file() or (run_dir / CHECKPOINT_DIR).is_dir()):
            raise CheckpointError(
                f"refusing to delete {run_dir}: it does not look like an mjx_cf run "
                f"(no {CONFIG_FILE} or {CHECKPOINT_DIR}/); remove it yourself or pick another --out"
            )
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir
