"""Files for results: atomic writes, trial records as CSV / JSON, ``results.json``.

Every writer goes through ``atomic_open``: the data is written to a temporary file in the
destination's directory, flushed and fsync-ed, then moved over the destination with
``os.replace``, so a reader (or a resumed run) sees the old file or the new one, never half.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import io
import json
import math
import os
import platform
import shlex
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

# DESIGN.md "Trial record": field -> type. grasp_pos is (x, y, z) or NaN.
TRIAL_FIELDS: dict[str, type] = {
    "suite": str,
    "task": str,
    "task_index": int,
    "seed": int,
    "omega": float,
    "guidance": str,
    "first_touched": int,
    "first_touched_name": str,
    "faithful_grounding": bool,
    "biased_grounding": bool,
    "faithful_success": bool,
    "biased_success": bool,
    "first_touch_step": int,
    "faithful_success_step": int,
    "biased_success_step": int,
    "grasp_pos": tuple,
    "invalid": bool,
}
# Optional fields the tables use when present (evaluate/ may add them).
OPTIONAL_FIELDS: dict[str, type] = {
    "head": str,
    "scene": str,
    "target_name": str,
    "faithful_subgoals": int,  # the most atoms of the instructed goal that held at once
    "num_subgoals": int,  # atoms of the instructed goal (2 in LIBERO-10's two-step tasks)
}
_GRASP_COLUMNS = ("grasp_x", "grasp_y", "grasp_z")
_NAN3 = (math.nan, math.nan, math.nan)


def command_line(module: str, argv: Sequence[str] | None = None) -> str:
    """The command a run was started with, as a user can paste it: `python -m module args`.

    `argv` is what the entry point's `main(argv)` parsed (None = this process's arguments);
    arguments are shell-quoted, so a knob point such as "preset=default train_seed=1" stays one.
    """
    args = sys.argv[1:] if argv is None else list(argv)
    return shlex.join(["python", "-m", module, *args])


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **kwargs):
    """Opens a temporary file next to ``path``; on clean exit it replaces ``path`` atomically.

    Args:
        path: destination file; its parent directory is created if missing.
        mode: ``'w'`` (text, utf-8 unless ``encoding`` is given) or ``'wb'``.
        **kwargs: passed to ``open`` (e.g. ``newline=''`` for csv).

    Yields:
        The open temporary file. On an exception it is deleted and ``path`` is untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open supports mode 'w' or 'wb', got {mode!r}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Writes ``text`` (utf-8) to ``path`` atomically; returns the path."""
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically; returns the path."""
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def to_jsonable(obj: Any) -> Any:
    """Converts numpy / Path values to JSON types and non-finite floats to ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, str):
        return obj
    if hasattr(obj, "__dataclass_fields__"):
        return to_jsonable({k: getattr(obj, k) for k in obj.__dataclass_fields__})
    raise TypeError(f"Cannot write {type(obj).__name__} to JSON; convert it to a dict/list first.")


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Writes strict JSON (NaN/inf as null) atomically; returns the path."""
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def read_json(path: str | os.PathLike) -> Any:
    """Reads a JSON file."""
    return json.loads(Path(path).read_text(encoding="utf-8"))


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Saves a matplotlib figure as PNG atomically; returns the path."""
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)
    return Path(path)


def _grasp(value) -> tuple[float, float, float]:
    if value is None:
        return _NAN3
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1 and math.isnan(arr[0]):
        return _NAN3
    if arr.size != 3:
        raise ValueError(f"grasp_pos must be (x, y, z) or NaN, got {value!r}.")
    return tuple(float(v) for v in arr)


def normalize_record(record: Mapping[str, Any], index: int | None = None) -> dict[str, Any]:
    """Checks a trial record and converts its values to plain python types.

    Args:
        record: one trial record (DESIGN.md "Trial record"); numpy scalars are fine.
        index: position in the list, for error messages.

    Returns:
        A new dict: schema fields typed, ``grasp_pos`` a 3-tuple of floats (NaN if none),
        extra fields kept (numpy scalars converted).

    Raises:
        KeyError: a required field is missing (names it and the record).
    """
    missing = [k for k in TRIAL_FIELDS if k not in record]
    if missing:
        where = f"record {index}" if index is not None else "record"
        raise KeyError(
            f"Trial {where} lacks field(s) {missing}; trial records follow DESIGN.md "
            f"'Trial record' (got keys {sorted(record)})."
        )
    out: dict[str, Any] = {}
    for key, value in record.items():
        kind = TRIAL_FIELDS.get(key) or OPTIONAL_FIELDS.get(key)
        if key == "grasp_pos":
            out[key] = _grasp(value)
        elif kind is bool:
            out[key] = bool(value)
        elif kind is int:
            out[key] = int(value)
        elif kind is float:
            out[key] = float(value)
        elif kind is str:
            out[key] = str(value)
        elif isinstance(value, np.generic):
            out[key] = value.item()
        else:
            out[key] = value
    return out


def normalize_records(records: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """``normalize_record`` over a sequence of records."""
    return [normalize_record(r, i) for i, r in enumerate(records)]


def _columns(records: Sequence[Mapping[str, Any]]) -> list[str]:
    extras = sorted({k for r in records for k in r} - set(TRIAL_FIELDS))
    base = [k for k in TRIAL_FIELDS if k != "grasp_pos"]
    return base + list(_GRASP_COLUMNS) + extras


def _cell(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # shortest repr: exact round trip
    return str(value)


def write_trials_csv(path: str | os.PathLike, records: Iterable[Mapping[str, Any]]) -> Path:
    """Writes trial records as CSV atomically; ``grasp_pos`` becomes grasp_x/y/z columns.

    Extra (non-DESIGN) fields are kept as columns after the schema ones, sorted by name.
    """
    rows = normalize_records(records)
    columns = _columns(rows)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for r in rows:
        flat = {**r, **dict(zip(_GRASP_COLUMNS, r["grasp_pos"], strict=True))}
        writer.writerow([_cell(flat.get(c, "")) for c in columns])
    return atomic_write_text(path, buf.getvalue())


def _parse_extra(text: str):
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _parse(kind: type, text: str):
    if kind is bool:
        if text not in ("true", "false"):
            raise ValueError(f"Expected 'true' or 'false', got {text!r}.")
        return text == "true"
    return kind(text)


def read_trials_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Reads a CSV written by ``write_trials_csv`` back into typed trial records.

    Schema fields get their DESIGN.md types; extra columns are parsed as bool ('true'/'false'),
    int, float or str, in that order, and an empty extra cell means the record lacked the field.
    """
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        records = []
        for line, row in enumerate(reader, start=2):
            rec: dict[str, Any] = {}
            try:
                for key, text in row.items():
                    if key in _GRASP_COLUMNS or (key not in TRIAL_FIELDS and text == ""):
                        continue  # empty non-schema cell: the record had no such field
                    kind = TRIAL_FIELDS.get(key) or OPTIONAL_FIELDS.get(key)
                    rec[key] = _parse(kind, text) if kind else _parse_extra(text)
                rec["grasp_pos"] = tuple(float(row[c]) for c in _GRASP_COLUMNS)
            except (KeyError, ValueError, TypeError) as e:
                raise ValueError(f"{path}:{line}: cannot read trial record: {e}") from e
            records.append(normalize_record(rec, line))
    return records


def record_to_json(record: Mapping[str, Any]) -> dict[str, Any]:
    """A trial record as strict-JSON-able dict (NaN grasp position -> null)."""
    rec = normalize_record(record)
    rec["grasp_pos"] = None if any(math.isnan(v) for v in rec["grasp_pos"]) else rec["grasp_pos"]
    return to_jsonable(rec)


def record_from_json(data: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of ``record_to_json``."""
    return normalize_record(data)


def versions() -> dict[str, str | None]:
    """Versions of python and the packages results depend on (None if not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    names = (
        "jax",
        "jaxlib",
        "mujoco",
        "mujoco-mjx",
        "warp-lang",
        "flax",
        "optax",
        "numpy",
        "matplotlib",
    )
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


# the x86 vector extensions XLA's CPU backend compiles for: float results (and so chaotic
# rollouts and trained weights) are reproducible on one machine, not across ones that differ here
_ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "amx_tile")


def host_cpu() -> dict[str, Any]:
    """This host's CPU: model name, logical cores and the vector extensions XLA uses."""
    model, flags = platform.processor() or platform.machine(), set()
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() in ("flags", "Features"):
                    flags = set(value.split())
                    break
    return {
        "model": model,
        "cpu_count": os.cpu_count(),
        "isa": [f for f in _ISA_FLAGS if f in flags],
    }


def describe_device(impl: str = "jax") -> dict[str, Any]:
    """The JAX devices of this process (of every process, in a multi-process run: then with
    ``num_processes``): backend, count, kinds and a one-line summary; with ``impl="warp"`` also
    the Warp graph mode the physics runs under (``env.warp_backend.graph_mode_name``) and the
    XLA GPU memory variables set (``warp_backend.share_gpu_memory``)."""
    import jax

    devices = jax.devices()
    kinds = sorted({d.device_kind for d in devices})
    out = {
        "backend": jax.default_backend(),
        "num_devices": len(devices),
        "device_kinds": kinds,
        "summary": f"{len(devices)} x {', '.join(kinds)} ({jax.default_backend()})",
        "host": platform.node(),
        "cpu": host_cpu(),
    }
    if jax.process_count() > 1:
        out["num_processes"] = jax.process_count()
        out["summary"] += f" in {jax.process_count()} processes"
    if impl == "warp":
        from mjx_cf.env.warp_backend import graph_mode_name, xla_memory_settings

        out["warp_graph_mode"] = graph_mode_name()
        out["xla_gpu_memory"] = xla_memory_settings()
    return out


def write_results_json(
    path: str | os.PathLike,
    *,
    config: Mapping[str, Any],
    seeds: Any,
    summary: Any = None,
    device: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Writes ``results.json``: config, seeds, package versions, device and a summary.

    Args:
        path: destination file.
        config: the run's configuration (JSON-able values).
        seeds: the seeds used (int, list or dict).
        summary: machine-readable results (e.g. ``tables.summarize(records)``).
        device: device description of the machine that ran the trials; ``None`` describes
            this process's devices (``describe_device()``).
        extra: more top-level keys (must not clash with the ones above).
    """
    payload = {
        "schema": "mjx_cf.results/1",
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "config": dict(config),
        "seeds": seeds,
        "versions": versions(),
        "device": dict(device) if device is not None else describe_device(),
        "summary": summary,
    }
    for key, value in (extra or {}).items():
        if key in payload:
            raise ValueError(f"extra key {key!r} clashes with a results.json field; rename it.")
        payload[key] = value
    return write_json(path, payload)
