"""Run stage: the planned sweeps through ``evaluate.sweep.run``, one chunk store per sweep.

Each sweep's results live in ``<out>/sweeps/<name>/`` (``sweep_args.ChunkStore``: ``run.json``
with the sweep's config, ``chunks/chunk_NNNNN.json`` written atomically), so a killed or
time-limited command loses at most the chunks in flight and the next command (``--resume``)
runs only the missing chunks.

Units are run in two waves: first one unit per distinct program (head, program, bucket, chunk
shape) so that the sweep library compiles distinct programs side by side, then the rest, which
lower to programs already in JAX's persistent compilation cache.
"""

from __future__ import annotations

import bisect
import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mjx_cf.env import warp_backend
from mjx_cf.evaluate import sweep as sweep_lib
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.metrics.io import describe_device
from mjx_cf.reproduce.experiments import PlannedSpec, split_of
from mjx_cf.reproduce.presets import Preset
from mjx_cf.sweep_args import ChunkStore, config_diff, with_defaults

SWEEP_DIR = "sweeps"


class ReproduceError(ValueError):
    """A problem with the output directory or inputs (message names the fix)."""


class OutOfTime(Exception):
    """Raised between chunks when the command's time budget would be exceeded."""


# distinct programs compiled per wave (the sweep compiles a wave's programs side by side on up to
# 8 threads): the full preset has 28, ~6 minutes of compiling on a 16-core GPU host (estimated),
# too much to risk in one wave of a 10-minute device command, so its first waves are cut into
# groups with a time check between
COMPILE_WAVE = 8


def store_for(out: Path, spec_name: str) -> ChunkStore:
    return ChunkStore(Path(out) / SWEEP_DIR / spec_name)


def spec_config(ps: PlannedSpec, run_config: dict) -> dict:
    """What defines a sweep's chunks (compared with its run.json on resume)."""
    return {"sweep": ps.spec.config(), "num_chunks": ps.num_chunks, "run": run_config}


def open_stores(out: Path, planned: Sequence[PlannedSpec], run_config: dict) -> list[ChunkStore]:
    """Opens (or creates) each sweep's chunk store; refuses one that holds another sweep."""
    stores = []
    for ps in planned:
        store = store_for(out, ps.spec.name)
        config = spec_config(ps, run_config)
        stored = store.read_run()
        if stored is not None:
            old = dict(stored["config"])  # a sweep made before a key existed ran with its default
            old["run"] = with_defaults(old.get("run", {}), config["run"])
            diff = config_diff(old, config)
            if diff:
                raise ReproduceError(
                    f"{store.root} holds a different sweep (differs in {', '.join(diff)}); "
                    "rerun with --overwrite to start the reproduction over."
                )
        else:
            store.root.mkdir(parents=True, exist_ok=True)
            store.write_run(config)
        stores.append(store)
    return stores


def rollout_config(preset: Preset) -> Callable[[int], RolloutConfig]:
    """The sweep library's ``rollout_cfg`` callback: the preset's protocol, horizon capped."""

    def cfg(max_steps: int) -> RolloutConfig:
        steps = max_steps if preset.max_steps is None else min(max_steps, preset.max_steps)
        return RolloutConfig(max_steps=steps, wait_steps=preset.wait_steps, replan=preset.replan)

    return cfg


def _program(unit: sweep_lib.Unit, chunk_size: int) -> tuple:
    shape = sweep_lib.chunk_shape(chunk_size, len(unit.batch.task_index), pad=True)
    return (unit.head, sweep_lib.program_of(unit.guidance), id(unit.batch.params), shape)


@dataclasses.dataclass
class RunStats:
    chunks_total: int = 0
    chunks_done_before: int = 0
    chunks_run: int = 0
    trials_run: int = 0
    seconds: float = 0.0
    complete: bool = False


def run_specs(
    planned: Sequence[PlannedSpec],
    stores: Sequence[ChunkStore],
    preset: Preset,
    deadline: float | None = None,
    progress: Callable[[int, float], None] | None = None,
    device: str | None = None,
    impl: str = "jax",
    flow_mode: str = "final",
) -> RunStats:
    """Runs every pending chunk of the planned sweeps (all in one global chunk numbering).

    Args:
        planned: the sweeps, with units numbered per sweep.
        stores: their chunk stores (``open_stores``).
        preset: protocol settings and chunk size.
        deadline: ``time.time()`` value after which no new chunk starts (the chunk in flight
            finishes and is written); None: no limit.
        progress: called with (trials, seconds) after every chunk.
        device: device summary stored in every chunk's meta.
        impl: the physics (``Env``'s).
        flow_mode: how the flow head's two branches mix (``guidance.cag.FLOW_MODES``).

    Returns:
        ``RunStats``; ``complete`` is False when the deadline stopped the run.
    """
    offsets, units, pending = [], [], set()
    stats = RunStats()
    total = 0
    for ps, store in zip(planned, stores, strict=True):
        offsets.append(total)
        units += [
            (dataclasses.replace(u, first_chunk=u.first_chunk + total), cs)
            for u, cs in zip(ps.units, ps.chunk_sizes, strict=True)
        ]
        pending |= {total + c for c in store.pending_chunks(ps.num_chunks)}
        total += ps.num_chunks
    stats.chunks_total = total
    stats.chunks_done_before = total - len(pending)
    device = device or describe_device()["summary"]
    longest = [0.0]
    last = [time.time()]

    def write_chunk(c: int, recs: list[dict]) -> None:
        k = bisect.bisect_right(offsets, c) - 1
        spec = planned[k].spec
        tagged = [{**r, "split": split_of(r["seed"]), "sweep": spec.name} for r in recs]
        stores[k].write_chunk(c - offsets[k], tagged, meta={"device": device})
        now = time.time()
        longest[0] = max(longest[0], now - last[0])
        last[0] = now
        stats.chunks_run += 1
        stats.trials_run += len(recs)
        if deadline is not None and now + 1.2 * longest[0] > deadline:
            raise OutOfTime

    def has_pending(u) -> bool:
        return any(c in pending for c in range(u.first_chunk, u.first_chunk + u.num_chunks))

    # wave 1: for each distinct program, the units of its first evaluator (same view, head and
    # program: one evaluator inside sweep.run) — distinct programs compile side by side,
    # COMPILE_WAVE programs per wave; wave 2: the rest, whose programs are then in the
    # persistent compilation cache
    first_group: dict[tuple, tuple] = {}
    first, rest = [], []
    for u, cs in units:
        if not has_pending(u):
            continue
        group = (id(u.batch), u.head, _program(u, cs)[1])
        chosen = first_group.setdefault(_program(u, cs), group)
        (first if chosen == group else rest).append((u, cs))
    waves: list[tuple[int, list]] = []
    for group, per_wave in ((first, COMPILE_WAVE), (rest, None)):
        by_size: dict[int, dict[tuple, list]] = {}
        for u, cs in group:
            by_size.setdefault(cs, {}).setdefault(_program(u, cs), []).append(u)
        for cs, programs in sorted(by_size.items()):
            lists = list(programs.values())
            step = per_wave or len(lists)
            waves += [(cs, sum(lists[i : i + step], [])) for i in range(0, len(lists), step)]
    t0 = time.time()
    longest_compile = [0.0]

    # the next wave's programs compile in background threads while this wave's chunks run
    # (XLA compiles release the GIL; a GPU's chunks wait on the device), if that fits the
    # deadline, and not for Warp on a GPU (`warp_backend.compiles_may_overlap_runs`);
    # MJX_CF_COMPILE_AHEAD=0 turns it off
    ahead_on = os.environ.get("MJX_CF_COMPILE_AHEAD", "1") != "0"
    ahead_on = ahead_on and warp_backend.compiles_may_overlap_runs(impl)
    pool = ThreadPoolExecutor(max(1, min(COMPILE_WAVE, os.cpu_count() or 1)))
    ahead: list = [None]  # (evaluators, prefetch time, futures) of the next wave

    def timed_compile(ev, params, size: int) -> float:
        ev.compile(params, size)
        return time.time()

    def compiled(started: float, k: int) -> None:  # wave k's compiles are done: chunks start
        last[0] = time.time()
        longest_compile[0] = max(longest_compile[0], last[0] - started)
        fits = deadline is None or last[0] + 1.2 * longest_compile[0] < deadline
        if ahead_on and k + 1 < len(waves) and fits:
            cs, wave = waves[k + 1]
            evaluators: dict = {}
            todo = sweep_lib.new_evaluators(
                wave, pending, cs, preset.seed, rollout_config(preset), evaluators,
                flow_mode=flow_mode, impl=impl, pad=True,
            )  # fmt: skip
            ahead[0] = (evaluators, time.time(), [pool.submit(timed_compile, *j) for j in todo])

    try:
        for k, (cs, wave) in enumerate(waves):
            now = time.time()
            if ahead[0] is None:
                # a wave compiles (as long as the longest so far) and runs at least one chunk
                if (
                    deadline is not None
                    and now + 1.2 * (longest_compile[0] + longest[0]) > deadline
                ):
                    raise OutOfTime
                evaluators, started = {}, now  # sweep.run compiles this wave's programs
            else:  # compiled ahead: its compile time runs from the prefetch to the last one done
                evaluators, started, futures = ahead[0]
                ahead[0] = None
                if futures:
                    done = max(f.result() for f in futures)
                    longest_compile[0] = max(longest_compile[0], done - started)
                started = time.time()
            last[0] = now
            sweep_lib.run(
                wave, pending, write_chunk, cs, preset.seed, rollout_config(preset),
                flow_mode=flow_mode, progress=progress, impl=impl,
                compiled=lambda t=started, k=k: compiled(t, k), pad=True, evaluators=evaluators,
            )  # fmt: skip
        stats.complete = True
    except OutOfTime:
        stats.complete = False
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    stats.seconds = time.time() - t0
    return stats


def read_split(stores: Sequence[ChunkStore], split: str) -> list[dict]:
    """Every record of one split (``'evaluation'`` / ``'validation'``) in the stores."""
    return [r for s in stores for r in s.read_records() if r.get("split") == split]


def devices_seen(stores: Sequence[ChunkStore]) -> list[str]:
    """The distinct devices named in the chunk files' meta."""
    from mjx_cf.metrics.io import read_json

    seen = []
    for s in stores:
        for i in s.completed_chunks():
            d = read_json(s.chunk_path(i)).get("meta", {}).get("device")
            if d and d not in seen:
                seen.append(d)
    return seen
