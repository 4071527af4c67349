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

An exported LoRA VA (R4) may store its adapters only: its ``policy`` item is ``{"ema_lora"}``
and its metadata's ``lora_base`` names the exported VLA they adapt (a path relative to the
export, and that checkpoint's checksum); ``load_policy`` loads the base and merges them.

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
from mjx_cf.policies import lora as lora_lib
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
) -> dict:
    """Writes one checkpoint step with per-item checksums in its metadata; returns that metadata.

    Arrays are copied to host first, so buffers donated by the next train step are safe.
    """
    host = {k: jax.device_get(v) for k, v in items.items()}
    metadata = dict(metadata, checksums={k: checksum(v) for k, v in host.items()})
    args = {k: ocp.args.StandardSave(v) for k, v in host.items()}
    manager.save(
        step, args=ocp.args.Composite(metadata=ocp.args.JsonSave(metadata), **args), force=True
    )
    manager.wait_until_finished()
    return metadata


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
    if "lora_base" in metadata:
        return model_config, graphdef, _load_adapted(root, step, metadata, abstract, use_ema)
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


def _restore_adapters(root: Path, step: int, config: ModelConfig) -> dict:
    """The EMA adapters an adapter export stores (shapes checked against ``config``)."""
    pure = model_lib.to_pure_dict(model_lib.abstract_params(config)[1])
    target = jax.eval_shape(
        lambda p: lora_lib.init_lora(p, config.lora_rank, jax.random.key(0)), pure
    )
    return restore_items(root, step, {"policy": {"ema_lora": target}})["policy"]["ema_lora"]


def _base_of(root: Path, metadata: dict) -> Path:
    """The base checkpoint an adapter export names, checked to be the one it was exported over."""
    record = metadata["lora_base"]
    base = (root.parent / record["path"]).resolve()
    where = f"adapter checkpoint {root.parent} (LoRA adapters over {record['path']})"
    if not base.exists():
        raise CheckpointError(
            f"{where}: its base {base} is not there; keep the base VLA's export where it was "
            "exported beside it (e.g. mjx_cf/checkpoints/vla_l1 beside va_lora_l1), or export "
            "the VA again without lora_base to store merged weights"
        )
    found = read_metadata(base)[2].get("checksums", {}).get("policy")
    if found != record["checksum"]:
        raise CheckpointError(
            f"{where}: the base at {base} has checksum {found}, the adapters were exported over "
            f"{record['checksum']}; restore that base, or export the VA again over this one"
        )
    return base


def _load_adapted(root: Path, step: int, metadata: dict, abstract, use_ema: bool) -> nnx.State:
    if not use_ema:
        raise CheckpointError(
            f"checkpoint {root / str(step)} is an adapter export: it keeps only EMA adapters "
            "(use_ema=True)"
        )
    config = run_config_of(metadata).model
    pure = model_lib.to_pure_dict(abstract)
    adapters = _restore_adapters(root, step, config)
    base = _base_of(root, metadata)
    _, _, base_params = load_policy(base)
    check_tree(
        model_lib.to_pure_dict(base_params), pure, f"the base {base} of adapter checkpoint {root}"
    )
    merged = lora_lib.merge_lora(
        model_lib.to_pure_dict(base_params),
        adapters,
        metadata["lora_base"]["scale"],
    )
    return model_lib.to_state(config, merged)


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
    lora_base: str | os.PathLike | None = None,
) -> Path:
    """Writes a small policy-only checkpoint (EMA weights + metadata, no optimizer state).

    Args:
      dtype: the dtype its floating-point weights are stored in (`STORED_DTYPES`): ``float16``
        halves the size; the weights load as float32 (rounded to float16's 11-bit mantissa).
      lora_base: for a LoRA run (``va_lora``, R4): an export of the VLA it adapts; only the EMA
        adapters are stored (in float32, a few percent of the weights), and the export loads as
        that base with the adapters merged. The base must hold the run's base weights (up to its
        stored dtype's rounding) and stay where it is relative to ``dst``.

    Weights the model never reads (a VA's word and stem tables but their padding row:
    ``model.zero_unread``) are stored as zeros, which compress away; outputs are unchanged, and
    the metadata's ``zeroed_unread`` names them.

    The result loads with ``load_policy(dst)`` and is what ``mjx_cf/checkpoints/`` ships.
    """
    if dtype not in STORED_DTYPES:
        raise CheckpointError(
            f"cannot export in dtype {dtype!r}: choose one of {list(STORED_DTYPES)}"
        )
    root, step, metadata = read_metadata(src, step)
    dst = Path(dst)
    if lora_base is not None:
        item, base_record = _adapters_over(root, step, metadata, Path(lora_base), dst)
        zeroed = []
    else:
        model_config, _, params = load_policy(src, step=step)
        pure, zeroed = model_lib.zero_unread(model_config, model_lib.to_pure_dict(params))
        pure = jax.tree.map(
            lambda x: x.astype(dtype) if np.issubdtype(x.dtype, np.floating) else x, pure
        )
        item, base_record = {"ema_params": pure}, None
    if dst.exists():
        if not overwrite:
            raise CheckpointError(f"{dst} exists; pass overwrite=True to replace it")
        shutil.rmtree(dst)
    metadata = dict(metadata)  # re-exporting an export keeps the run it came from
    metadata.setdefault("exported_from", str(root / str(step)))
    for key in ("stored_dtype", "zeroed_unread", "lora_base"):
        metadata.pop(key, None)
    if dtype != "float32" and base_record is None:
        metadata["stored_dtype"] = dtype
    if zeroed:
        metadata["zeroed_unread"] = zeroed
    if base_record is not None:
        metadata["lora_base"] = base_record
    manager = make_manager(dst / CHECKPOINT_DIR, max_to_keep=1)
    metadata = save_items(manager, step, {"policy": item}, metadata)
    manager.close()
    (dst / CONFIG_FILE).write_text(json.dumps(metadata, indent=2, sort_keys=True))
    return dst


def _adapters_over(root: Path, step: int, metadata: dict, base: Path, dst: Path):
    """``({"ema_lora": adapters}, lora_base record)`` of a LoRA run or an adapter export,
    checked to adapt the weights ``base`` holds."""
    from mjx_cf.policies import training  # training imports this module

    config = run_config_of(metadata)
    where = root / str(step)
    if config.model.lora_rank == 0:
        raise CheckpointError(
            f"lora_base given, but {where} is not a LoRA run (model.lora_rank=0): export it "
            "without lora_base"
        )
    if "lora_base" in metadata:  # an adapter export: its adapters over its own base
        adapters = _restore_adapters(root, step, config.model)
        trained_on = model_lib.to_pure_dict(load_policy(_base_of(root, metadata))[2])
    elif (where / "train").is_dir():
        state = training.restore_state(root, step, config)
        adapters, trained_on = state.ema_params, state.base_params
    else:
        raise CheckpointError(
            f"{where} holds no adapters (an export with merged weights); export the LoRA run "
            "directory written by mjx_cf.train"
        )
    base_root, _, base_meta = read_metadata(base)
    found = model_lib.to_pure_dict(load_policy(base)[2])
    check_tree(found, trained_on, f"lora_base {base} (the VLA the adapters adapt)")
    stored = base_meta.get("stored_dtype", "float32")
    rounded = jax.tree.map(lambda x: x.astype(stored).astype(x.dtype), trained_on)
    if not all(jax.tree.leaves(jax.tree.map(np.array_equal, rounded, found))):
        raise CheckpointError(
            f"the adapters of {where} were trained on other weights than {base}'s (their base: "
            f"{metadata.get('init')}); pass the export of that run as lora_base"
        )
    record = {
        "path": os.path.relpath(base_root.parent.resolve(), dst.resolve()),
        "checksum": base_meta["checksums"]["policy"],
        "scale": 1.0,
    }
    return {"ema_lora": jax.device_get(adapters)}, record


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
