"""What every benchmark shares: machine description, JSON output, compile accounting, tables.

Nothing here simulates or evaluates: the benchmarks call the library (`mjx_cf.env`,
`mjx_cf.evaluate`, `mjx_cf.guidance`) for that. This module only measures and reports.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import platform
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.metrics.io import command_line, describe_device, host_cpu, versions

TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
LOWER_EVENT = "/jax/core/compile/jaxpr_to_mlir_module_duration"
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


def parse_ints(text: str) -> list[int]:
    """`'16,64'` -> `[16, 64]`."""
    return [int(x) for x in str(text).split(",") if x.strip()]


def parse_names(text: str) -> list[str]:
    """`'l1,flow'` -> `['l1', 'flow']`."""
    return [x.strip() for x in str(text).split(",") if x.strip()]


def parse_suites(text: str) -> list[str]:
    """`all` (every LIBERO-CF suite) or a comma list of suite names / aliases, canonicalized."""
    from mjx_cf.scenes.registry import ALIASES, CF_SUITES

    return list(CF_SUITES) if text == "all" else [ALIASES.get(s, s) for s in parse_names(text)]


ENV_KEYS = ("XLA_FLAGS", "XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_PYTHON_CLIENT_MEM_FRACTION",
            "JAX_COMPILATION_CACHE_DIR", "CUDA_VISIBLE_DEVICES")  # fmt: skip


def machine() -> dict[str, Any]:
    """Date, host, JAX devices and package versions of this process."""
    devices = jax.devices()
    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "device": f"{devices[0].platform}:{devices[0].device_kind}",
        "jax_devices": [str(d) for d in devices],
        "jax": describe_device(),
        "host": {
            "node": platform.node(),
            **host_cpu(),
            "platform": platform.platform(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        },
        "versions": versions(),
        # settings read from the environment that change what is measured (a command line
        # alone does not show them: e.g. XLA_FLAGS=--xla_gpu_autotune_level=0)
        "environment": {
            k: v for k, v in sorted(os.environ.items()) if k in ENV_KEYS or k.startswith("MJX_CF_")
        },
    }


class Report:
    """A benchmark's JSON document, rewritten after every measurement (a timeout keeps the rest)."""

    def __init__(self, name: str, module: str, argv, path: str | None, config: dict):
        self.path = Path(path) if path else None
        self.doc: dict[str, Any] = {
            "benchmark": name,
            "command": command_line(module, argv),
            **machine(),
            "config": config,
            "complete": False,
        }

    def __getitem__(self, key):
        return self.doc[key]

    def __setitem__(self, key, value):
        self.doc[key] = value
        self.save()

    def append(self, key: str, row: dict) -> None:
        self.doc.setdefault(key, []).append(row)
        self.save()

    def save(self, complete: bool = False) -> None:
        if complete:
            self.doc["complete"] = True
            self.doc["finished"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.doc, indent=2, default=_jsonable))
        tmp.replace(self.path)


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if dataclasses.is_dataclass(x):
        return dataclasses.asdict(x)
    return str(x)


@dataclasses.dataclass
class CompileLog:
    """JAX's own compile events (jax.monitoring) seen while the `compile_events` context was open."""

    traces: int = 0
    compiles: int = 0
    trace_s: float = 0.0
    lower_s: float = 0.0
    compile_s: float = 0.0
    by_function: dict = dataclasses.field(default_factory=dict)

    def big(self, min_s: float = 1.0) -> int:
        """Backend compiles that took >= min_s (programs, not eager one-op helpers)."""
        return sum(1 for d in self.by_function.get("_durations", []) if d >= min_s)

    def as_dict(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k != "by_function"}
        d["programs"] = {k: v for k, v in self.by_function.items() if k != "_durations"}
        return d


@contextlib.contextmanager
def compile_events():
    """Counts traces and backend compiles (and their seconds) inside the block.

    Yields a `CompileLog`, filled as events arrive. Per function name (`jit(one)` is the
    evaluator's program) `by_function[name] = [compiles, seconds]`.
    """
    log = CompileLog()
    log.by_function["_durations"] = []
    lock = threading.Lock()

    def listener(event: str, duration: float, **kwargs):
        with lock:
            if event == TRACE_EVENT:
                log.traces += 1
                log.trace_s += duration
            elif event == LOWER_EVENT:
                log.lower_s += duration
            elif event == COMPILE_EVENT:
                log.compiles += 1
                log.compile_s += duration
                log.by_function["_durations"].append(duration)
                name = str(kwargs.get("fun_name", "?"))
                n, s = log.by_function.get(name, (0, 0.0))
                log.by_function[name] = [n + 1, s + duration]

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield log
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


class TraceCounter:
    """Wraps a function traced inside `jit`; `.traces` counts how often JAX traced it."""

    def __init__(self, fn: Callable):
        self.fn, self.traces = fn, 0

    def __call__(self, *args, **kwargs):
        self.traces += 1  # a Python side effect: runs at trace time only
        return self.fn(*args, **kwargs)


def memory_stats() -> dict[str, int] | None:
    """The first device's allocator stats (GPU/TPU; None on CPU, which keeps none)."""
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 - backends without the API
        return None
    if not stats:
        return None
    keep = ("bytes_in_use", "peak_bytes_in_use", "bytes_limit", "bytes_reserved")
    return {k: int(stats[k]) for k in keep if k in stats}


def compiled_memory(compiled) -> dict[str, int] | None:
    """XLA's memory analysis of one compiled program (argument/output/temp bytes)."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001 - not every backend implements it
        return None
    if m is None:
        return None
    fields = (
        "argument_size_in_bytes",
        "output_size_in_bytes",
        "temp_size_in_bytes",
        "alias_size_in_bytes",
    )
    out = {f: int(getattr(m, f, 0)) for f in fields}
    out["total_bytes"] = (
        out["argument_size_in_bytes"]
        + out["output_size_in_bytes"]
        + out["temp_size_in_bytes"]
        - out["alias_size_in_bytes"]
    )
    return out


def precompile_evaluator(ev, policy_params, chunk_size: int):
    """Compiles an `Evaluator`'s program for one chunk size ahead of the first call.

    Uses `Evaluator.compile` where the library has it (the executable is kept and used by
    `run_chunk`); otherwise lowers the evaluator's jitted function with the argument specs
    `run_chunk` builds (jit then keeps the executable). Returns (seconds, XLA memory analysis).
    """
    size = -(-chunk_size // ev.num_devices) * ev.num_devices
    t0 = time.perf_counter()
    if hasattr(ev, "compile"):
        ev.compile(policy_params, chunk_size)
        compiled = getattr(ev, "_compiled", {}).get(size)
    else:
        specs = [
            jax.ShapeDtypeStruct((size,), dt, sharding=ev.sharding)
            for dt in (np.int32, np.int32, np.float32)
        ]
        compiled = ev._fn.lower(policy_params, *specs).compile()
    return time.perf_counter() - t0, None if compiled is None else compiled_memory(compiled)


def run_parallel(jobs: Sequence[Callable[[], Any]], threads: int) -> list[Any]:
    """Runs zero-argument jobs (compiles) on `threads` threads; XLA compiles release the GIL."""
    if threads <= 1 or len(jobs) <= 1:
        return [job() for job in jobs]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        return list(pool.map(lambda job: job(), jobs))


def compile_all(
    jobs: Sequence[Callable[[], Any]], threads: int, rep: Report
) -> tuple[list[Any], float, CompileLog]:
    """Runs the compile jobs (`run_parallel`), records wall time and JAX's compile events in
    ``rep["compile"]``, prints one line; returns (the jobs' results in order, wall s, the log)."""
    t0 = time.perf_counter()
    with compile_events() as log:
        done = run_parallel(jobs, threads)
    wall = time.perf_counter() - t0
    rep["compile"] = {"wall_s": wall, "threads": threads, "events": log.as_dict()}
    print(f"  compiled {len(jobs)} programs in {wall:.1f} s ({threads} thread(s))")
    return done, wall, log


def timed(fn: Callable[[], Any], repeats: int = 1) -> tuple[float, Any]:
    """(best wall seconds of `repeats` calls, last result), blocking on the result each time."""
    best, out = float("inf"), None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best, out


def synthetic_obs(batch: int, num_tokens: int, num_features: int, rng=0) -> dict[str, jax.Array]:
    """A batched observation of DESIGN.md's shapes with random values (policy cost does not
    depend on the values: no data-dependent control flow in the models)."""
    k1, k2 = jax.random.split(jax.random.PRNGKey(rng))
    return {
        "proprio": jax.random.uniform(k1, (batch, 7), minval=-0.5, maxval=0.5),
        "objects": 0.1 * jax.random.normal(k2, (batch, num_tokens, num_features)),
        "object_mask": jnp.ones((batch, num_tokens), bool).at[:, -2:].set(False),
    }


def print_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A table on stdout (rich when installed, plain text otherwise)."""
    cells = [[_cell(v) for v in row] for row in rows]
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:
        widths = [
            max(len(c), *(len(r[i]) for r in cells)) if cells else len(c)
            for i, c in enumerate(columns)
        ]
        print(f"\n# {title}")
        print("  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)))
        for r in cells:
            print("  ".join(v.rjust(w) for v, w in zip(r, widths, strict=True)))
        return
    table = Table(title=title, title_justify="left")
    for c in columns:
        table.add_column(c, justify="right")
    for r in cells:
        table.add_row(*r)
    widths = [max([len(c), *(len(r[i]) for r in cells)]) for i, c in enumerate(columns)]
    Console(width=max(100, sum(w + 3 for w in widths) + 1)).print(table)


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    if isinstance(v, float | np.floating):
        v = float(v)
        if v != v:
            return "nan"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        if abs(v) >= 0.01 or v == 0:
            return f"{v:.3f}"
        return f"{v:.2e}"
    return str(v)


def mib(nbytes: int | None) -> float | None:
    return None if nbytes is None else nbytes / 2**20
