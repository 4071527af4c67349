"""Demo datasets on disk (``manifest.json`` + ``arrays.npz``) and a learnable synthetic toy.

A dataset directory holds::

    arrays.npz     proprio f32[N, 7], objects f32[N, T, F], object_mask bool[N, T],
                   tokens i32[N, L], actions f32[N, H, 7] (expert chunk starting at the step),
                   action_mask bool[N, H] (False past the episode end), episode i32[N],
                   task_id i32[N]
    manifest.json  {format_version, num_samples, horizon, data_config, tasks:
                    [{suite, name, instruction, num_episodes}], created_by}

with ``T = 10``, ``F = 16``, ``L = 24`` (DESIGN.md).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mjx_cf.policies import tokenizer

FORMAT_VERSION = 1
NUM_TOKENS = 10
NUM_FEATURES = 16
ARRAYS_FILE = "arrays.npz"
MANIFEST_FILE = "manifest.json"

# key -> (dtype, shape with "N"/"H" placeholders)
ARRAY_SPECS: dict[str, tuple[np.dtype, tuple]] = {
    "proprio": (np.dtype(np.float32), ("N", 7)),
    "objects": (np.dtype(np.float32), ("N", NUM_TOKENS, NUM_FEATURES)),
    "object_mask": (np.dtype(bool), ("N", NUM_TOKENS)),
    "tokens": (np.dtype(np.int32), ("N", tokenizer.MAX_TOKENS)),
    "actions": (np.dtype(np.float32), ("N", "H", 7)),
    "action_mask": (np.dtype(bool), ("N", "H")),
    "episode": (np.dtype(np.int32), ("N",)),
    "task_id": (np.dtype(np.int32), ("N",)),
}
MANIFEST_KEYS = ("format_version", "num_samples", "horizon", "data_config", "tasks", "created_by")
TASK_KEYS = ("suite", "name", "instruction", "num_episodes")


class DatasetError(ValueError):
    """A dataset directory that is missing, malformed or inconsistent."""


@dataclasses.dataclass(frozen=True)
class Dataset:
    """A loaded demo dataset: host numpy arrays (see module doc) and the manifest."""

    arrays: dict[str, np.ndarray]
    manifest: dict[str, Any]

    @property
    def num_samples(self) -> int:
        return int(self.arrays["proprio"].shape[0])

    @property
    def horizon(self) -> int:
        return int(self.arrays["actions"].shape[1])


def validate_arrays(arrays: dict[str, np.ndarray]) -> tuple[int, int]:
    """Checks keys, dtypes and shapes of dataset arrays.

    Returns:
      ``(N, H)``.

    Raises:
      DatasetError: naming the key and the expected vs found shape / dtype.
    """
    missing = [k for k in ARRAY_SPECS if k not in arrays]
    if missing:
        raise DatasetError(
            f"dataset arrays are missing keys {missing}; expected {list(ARRAY_SPECS)}"
        )
    extra = [k for k in arrays if k not in ARRAY_SPECS]
    if extra:
        raise DatasetError(
            f"dataset arrays have unknown keys {extra}; expected {list(ARRAY_SPECS)}"
        )
    n = int(np.shape(arrays["proprio"])[0]) if np.ndim(arrays["proprio"]) else -1
    h = int(np.shape(arrays["actions"])[1]) if np.ndim(arrays["actions"]) >= 2 else -1
    sizes = {"N": n, "H": h}
    for key, (dtype, spec) in ARRAY_SPECS.items():
        value = arrays[key]
        expected = tuple(sizes.get(s, s) if isinstance(s, str) else s for s in spec)
        shape = tuple(np.shape(value))
        if shape != expected:
            names = "[" + ", ".join(str(s) for s in spec) + "]"
            raise DatasetError(
                f"dataset key {key!r}: expected shape {expected} ({names} with N={n}, H={h}), "
                f"found {shape}"
            )
        found = np.asarray(value).dtype
        if found != dtype:
            raise DatasetError(f"dataset key {key!r}: expected dtype {dtype}, found {found}")
    if n < 1 or h < 1:
        raise DatasetError(
            f"dataset must have N >= 1 samples and horizon H >= 1, found N={n}, H={h}"
        )
    return n, h


def validate_manifest(manifest: dict[str, Any], num_samples: int, horizon: int) -> None:
    """Checks the manifest's keys and that it agrees with the arrays."""
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise DatasetError(f"manifest is missing keys {missing}; expected {list(MANIFEST_KEYS)}")
    if manifest["format_version"] != FORMAT_VERSION:
        raise DatasetError(
            f"manifest format_version: expected {FORMAT_VERSION}, found {manifest['format_version']}"
        )
    if manifest["num_samples"] != num_samples:
        raise DatasetError(
            f"manifest num_samples={manifest['num_samples']} but arrays have N={num_samples}"
        )
    if manifest["horizon"] != horizon:
        raise DatasetError(f"manifest horizon={manifest['horizon']} but actions have H={horizon}")
    if not isinstance(manifest["data_config"], dict):
        raise DatasetError("manifest data_config must be a dict")
    for i, task in enumerate(manifest["tasks"]):
        absent = [k for k in TASK_KEYS if k not in task]
        if absent:
            raise DatasetError(
                f"manifest tasks[{i}] is missing keys {absent}; expected {list(TASK_KEYS)}"
            )


def save_dataset(
    directory: str | os.PathLike,
    arrays: dict[str, np.ndarray],
    manifest: dict[str, Any],
    *,
    overwrite: bool = False,
) -> Path:
    """Validates and writes a dataset atomically (temp dir in the same parent, then rename).

    Args:
      directory: target directory (must not exist unless ``overwrite``).
      arrays: the arrays of the module doc.
      manifest: the manifest (``num_samples``/``horizon`` must match the arrays).
      overwrite: replace an existing directory.

    Returns:
      The directory path.
    """  # fmt: skip
    directory = Path(directory)
    n, h = validate_arrays(arrays)
    validate_manifest(manifest, n, h)
    if directory.exists() and not overwrite:
        raise DatasetError(f"{directory} exists; pass overwrite=True to replace it")
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.tmp-", dir=directory.parent))
    try:
        np.savez_compressed(tmp / ARRAYS_FILE, **{k: np.asarray(arrays[k]) for k in ARRAY_SPECS})
        (tmp / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True))
        if directory.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{directory.name}.old-", dir=directory.parent))
            os.rename(directory, trash / "old")
            os.rename(tmp, directory)
            shutil.rmtree(trash)
        else:
            os.rename(tmp, directory)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return directory


def load_dataset(directory: str | os.PathLike) -> Dataset:
    """Loads and validates a dataset directory.

    Raises:
      DatasetError: missing files, bad keys, shapes or dtypes (named with expected vs found).
    """
    directory = Path(directory)
    for name in (ARRAYS_FILE, MANIFEST_FILE):
        if not (directory / name).is_file():
            raise DatasetError(
                f"{directory} is not a dataset: {name} not found (expected {ARRAYS_FILE} + {MANIFEST_FILE})"
            )
    try:
        manifest = json.loads((directory / MANIFEST_FILE).read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{directory / MANIFEST_FILE} is not valid JSON: {e}") from None
    try:
        with np.load(directory / ARRAYS_FILE, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise DatasetError(f"could not read {directory / ARRAYS_FILE}: {e}") from None
    n, h = validate_arrays(arrays)
    validate_manifest(manifest, n, h)
    return Dataset(arrays=arrays, manifest=manifest)


# ---------------------------------------------------------------------------------------------
# Synthetic toy: "move to the <colour> block". The target is chosen by the instruction among
# several present objects of distinct colours, so a policy must use both vision and language.

SYNTHETIC_COLOURS = {
    "red": (0.9, 0.1, 0.1),
    "green": (0.1, 0.8, 0.2),
    "blue": (0.1, 0.2, 0.9),
    "yellow": (0.9, 0.9, 0.1),
    "purple": (0.6, 0.1, 0.8),
    "orange": (1.0, 0.5, 0.0),
}
SYNTHETIC_TEMPLATES = ("pick up the {} block", "grasp the {} block", "move to the {} one")
ACTION_SCALE = 0.05  # m per unit of translation action (DESIGN.md)


def tokens_at(
    dataset: Dataset, max_tokens: int, vocab_size: int = tokenizer.VOCAB_SIZE
) -> np.ndarray:
    """i32[N, max_tokens]: every sample's instruction re-encoded at another length, from the
    manifest's task instructions (``task_id``); null-instruction samples stay null.

    Raises:
      DatasetError: when the stored tokens are not those instructions' (checked at their own
        length), so a re-encoding would change what the corpus says.
    """
    stored = dataset.arrays["tokens"]
    texts = [t["instruction"] for t in dataset.manifest["tasks"]]
    task_id = dataset.arrays["task_id"]
    null = ~np.any(stored != 0, axis=1)
    same = tokenizer.tokenize_batch(texts, vocab_size, stored.shape[1])[task_id]
    bad = np.nonzero(~null & np.any(same != stored, axis=1))[0]
    if len(bad):
        raise DatasetError(
            f"{len(bad)} samples' tokens (first: sample {bad[0]}, task {int(task_id[bad[0]])}) are "
            "not their task's instruction as the manifest gives it, so they cannot be re-encoded at "
            f"max_tokens={max_tokens}; regenerate the corpus or train with "
            f"model.max_tokens={stored.shape[1]}"
        )
    out = tokenizer.tokenize_batch(texts, vocab_size, max_tokens)[task_id]
    out[null] = 0
    return out


def expert_chunk(ee: np.ndarray, target: np.ndarray, horizon: int) -> np.ndarray:
    """The toy expert's chunk from ``ee f32[3]`` towards ``target f32[3]`` -> ``f32[H, 7]``."""
    ee = np.array(ee, np.float64)
    chunk = np.zeros((horizon, 7), np.float32)
    for k in range(horizon):
        delta = target - ee
        a = np.clip(delta / ACTION_SCALE, -1.0, 1.0)
        chunk[k, 0:3] = a
        chunk[k, 6] = 1.0 if np.linalg.norm(delta) < 0.01 else -1.0
        ee = ee + ACTION_SCALE * a
    return chunk


def make_synthetic_dataset(
    rng: np.random.Generator | int,
    n: int,
    *,
    horizon: int = 8,
    num_objects: int = 3,
    end_prob: float = 0.1,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A learnable toy: move to the object whose colour word is in the instruction.

    Each sample has ``num_objects`` blocks of distinct colours in random slots and places, a
    random end-effector position, an instruction naming one of the colours, and the expert chunk
    towards that block. With prob ``end_prob`` the episode ends inside the chunk
    (``action_mask`` False after a random step).

    Args:
      rng: numpy generator or seed.
      n: samples.
      horizon: chunk length ``H``.
      num_objects: present blocks per sample (<= number of colours).
      end_prob: fraction of samples whose chunk is truncated by an episode end.

    Returns:
      ``(arrays, manifest)`` ready for ``save_dataset``; ``task_id`` indexes
      ``SYNTHETIC_COLOURS``; ``arrays`` additionally satisfies ``validate_arrays``.
    """  # fmt: skip
    rng = np.random.default_rng(rng)
    names = list(SYNTHETIC_COLOURS)
    if not 1 <= num_objects <= min(len(names), NUM_TOKENS):
        raise ValueError(
            f"num_objects must be in [1, {min(len(names), NUM_TOKENS)}], got {num_objects}"
        )
    arrays = {k: np.zeros(tuple(n if s == "N" else horizon if s == "H" else s for s in spec), dt)
              for k, (dt, spec) in ARRAY_SPECS.items()}  # fmt: skip
    instructions = {}
    for i in range(n):
        colours = rng.choice(len(names), num_objects, replace=False)
        slots = rng.choice(NUM_TOKENS, num_objects, replace=False)
        xy = rng.uniform(-0.25, 0.25, (num_objects, 2))
        for c, s, p in zip(colours, slots, xy, strict=True):
            yaw = rng.uniform(-np.pi, np.pi)
            feat = np.zeros(NUM_FEATURES, np.float32)
            feat[0:3] = (p[0], p[1], 0.02)
            feat[3:5] = (np.cos(yaw), np.sin(yaw))
            feat[5:8] = 0.04
            feat[8:11] = np.clip(
                np.array(SYNTHETIC_COLOURS[names[c]]) + rng.normal(0, 0.03, 3), 0, 1
            )
            feat[11] = 1.0  # solid
            arrays["objects"][i, s] = feat
            arrays["object_mask"][i, s] = True
        pick = rng.integers(num_objects)
        target_colour = int(colours[pick])
        target = arrays["objects"][i, slots[pick], 0:3].astype(np.float64)
        ee = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.02, 0.3)])
        arrays["proprio"][i] = (*ee, 0.0, 0.0, 0.0, 1.0)
        text = SYNTHETIC_TEMPLATES[rng.integers(len(SYNTHETIC_TEMPLATES))].format(
            names[target_colour]
        )
        instructions.setdefault(target_colour, text)
        arrays["tokens"][i] = tokenizer.tokenize(text)
        arrays["actions"][i] = expert_chunk(ee, target, horizon)
        end = rng.integers(1, horizon) if rng.uniform() < end_prob else horizon
        arrays["action_mask"][i, :end] = True
        arrays["episode"][i] = i
        arrays["task_id"][i] = target_colour
    counts = np.bincount(arrays["task_id"], minlength=len(names))
    manifest = {
        "format_version": FORMAT_VERSION,
        "num_samples": n,
        "horizon": horizon,
        "data_config": {"kind": "synthetic", "num_objects": num_objects, "end_prob": end_prob},
        "tasks": [
            {"suite": "synthetic", "name": f"move_to_{names[c]}",
             "instruction": instructions.get(c, SYNTHETIC_TEMPLATES[0].format(names[c])),
             "num_episodes": int(counts[c])}
            for c in range(len(names))
        ],
        "created_by": "mjx_cf.policies.dataset.make_synthetic_dataset",
    }  # fmt: skip
    return arrays, manifest
