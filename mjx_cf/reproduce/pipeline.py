"""The reproduction as one library call: check -> plan -> run (resumable) -> select -> report.

Nothing is written before the preset, the checkpoints and the output directory have been
checked. A command with a time budget stops between chunks and can be continued with
``resume=True`` (the CLI's ``--resume``) as often as needed; the report is written by the
command that completes the last chunk.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from mjx_cf.evaluate import sweep as sweep_lib
from mjx_cf.metrics.io import command_line, describe_device
from mjx_cf.reproduce import analysis, execute, experiments, report, tuning
from mjx_cf.reproduce.presets import Preset, get_preset, with_heads
from mjx_cf.sweep_args import ChunkStore, check_flow_mode, check_impl, check_out_dir

COMPILE_CACHE = ".jax_cache"
# time kept free at the end of a budgeted command for selection and the report
REPORT_RESERVE_S = 45.0


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What a call did.

    Attributes:
        complete: every chunk is done and the report is written.
        chunks_total: chunks planned so far (phase 2 is planned once validation is complete).
        chunks_done: chunks with a complete file.
        wall_s: seconds this call took.
        written: the report's files (None unless complete).
        omega_star: the selected omega per head (None before validation is complete).
    """

    complete: bool
    chunks_total: int
    chunks_done: int
    wall_s: float
    written: report.Written | None = None
    omega_star: dict[str, float] | None = None


def run_config(
    preset: Preset, checkpoints: str | None, impl: str = "jax", flow_mode: str = "final"
) -> dict[str, Any]:
    """The configuration that defines a reproduction (stored in ``run.json``)."""
    return {
        "kind": "mjx_cf.reproduce",
        "preset": preset.config(),
        "checkpoints": "bundled" if checkpoints is None else os.path.abspath(checkpoints),
        "impl": impl,
        "flow_mode": flow_mode,
    }


def check_inputs(
    preset_name: str,
    out: str | os.PathLike,
    checkpoints: str | None,
    resume: bool,
    overwrite: bool,
    impl: str = "jax",
    flow_mode: str = "final",
    heads: str | None = None,
) -> tuple[Preset, dict, str, dict]:
    """Checks everything before anything is written.

    Returns:
        (preset, run config, out state 'fresh' / 'resume' / 'overwrite', loaded policies).

    Raises:
        presets.PresetError, sweep.PolicyLoadError, sweep_args.SweepArgError: one clear message.
    """
    preset = with_heads(get_preset(preset_name), heads)
    check_impl(impl)
    check_flow_mode(
        flow_mode, preset.heads,
        f"preset {preset.name!r} runs the {' and '.join(preset.heads)} head only: drop "
        "--flow-mode, or add the flow head (--heads flow or --heads l1,flow)",
    )  # fmt: skip
    if checkpoints is not None and not Path(checkpoints).is_dir():
        raise sweep_lib.PolicyLoadError(
            f"--checkpoints {checkpoints!r} is not a directory; give a directory laid out like "
            "mjx_cf/checkpoints (vla_l1, vla_dropout_l1, va_l1, va_lora_l1, ... per head)."
        )
    policies = experiments.load_policies(preset, checkpoints)
    config = run_config(preset, checkpoints, impl, flow_mode)
    state = check_out_dir(Path(out), config, resume, overwrite)
    return preset, config, state, policies


def enable_compile_cache(path: Path) -> str:
    """Points JAX's persistent compilation cache at ``path`` unless one is configured already."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    return str(path)


def reproduce(
    preset_name: str,
    out: str | os.PathLike,
    *,
    checkpoints: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    max_seconds: float | None = None,
    command: str | None = None,
    log: Callable[[str], None] = print,
    progress: Callable[[int, float], None] | None = None,
    impl: str = "jax",
    flow_mode: str = "final",
    heads: str | None = None,
) -> Outcome:
    """Runs (or continues) a reproduction in ``out``.

    Args:
        preset_name: ``tiny``, ``quick`` or ``full`` (``presets.PRESETS``).
        out: the output directory.
        checkpoints: a checkpoint directory laid out like the bundled one; None: bundled.
        resume: continue the reproduction in ``out``.
        overwrite: replace what ``out`` holds.
        max_seconds: time budget of this call; it stops between chunks (resume later).
        command: the command line, for the report.
        log: progress messages.
        progress: per-chunk callback (trials, seconds).
        impl: the physics, ``'jax'`` or ``'warp'`` (``Env``'s; warp runs on one device).
        flow_mode: how CAG mixes the flow head's branches: ``'final'`` (the final action
            chunks, as the original code) or ``'velocity'`` (the velocity at every integration
            step); the L1 head is unaffected.
        heads: run only these policy heads (comma separated, among ``l1``, ``flow``); None: the
            preset's.

    Returns:
        ``Outcome``.

    Raises:
        presets.PresetError, sweep.PolicyLoadError, sweep_args.SweepArgError: bad input
            (nothing written).
        execute.ReproduceError: a sweep directory inside ``out`` holds another sweep.
    """
    t0 = time.time()
    preset, config, state, policies = check_inputs(
        preset_name, out, checkpoints, resume, overwrite, impl, flow_mode, heads
    )
    out = Path(out)
    root = ChunkStore(out)
    if state == "overwrite":
        root.clear()
    out.mkdir(parents=True, exist_ok=True)
    if state != "resume":
        root.write_run(config)
    cache = enable_compile_cache(out / COMPILE_CACHE)
    deadline = None if max_seconds is None else t0 + max_seconds - REPORT_RESERVE_S
    device = describe_device(impl)
    log(
        f"reproduce: preset {preset.name}, out {out}, device {device['summary']}, physics {impl}, "
        f"flow mode {flow_mode}, JAX cache {cache}"
    )

    batches = experiments.canonical_batches(preset)
    sizes = experiments.chunk_sizes(preset, batches)
    phase1 = [
        experiments.plan_spec(s, preset, batches, sizes, policies)
        for s in experiments.phase1_specs(preset)
    ]
    stores1 = execute.open_stores(out, phase1, config)
    _log_plan(log, "phase 1", phase1, stores1)
    for line in sweep_lib.truncated_instructions([u for ps in phase1 for u in ps.units]):
        log("  " + line)
    s1 = execute.run_specs(
        phase1, stores1, preset, deadline, progress, device["summary"], impl, flow_mode
    )
    total = s1.chunks_total
    if not s1.complete:
        done = s1.chunks_done_before + s1.chunks_run
        return Outcome(False, total, done, time.time() - t0)

    validation = execute.read_split(stores1, "validation")
    omega_star, cands = tuning.select_omega(validation, preset.heads, preset.cf_suites)
    log(
        "omega selected on the validation trials: "
        + ", ".join(f"{h} {w:g}" for h, w in omega_star.items())
    )
    phase2 = [
        experiments.plan_spec(s, preset, batches, sizes, policies)
        for s in experiments.phase2_specs(preset, omega_star)
    ]
    stores2 = execute.open_stores(out, phase2, config)
    _log_plan(log, "phase 2", phase2, stores2)
    s2 = execute.run_specs(
        phase2, stores2, preset, deadline, progress, device["summary"], impl, flow_mode
    )
    total += s2.chunks_total
    done = total - (s2.chunks_total - s2.chunks_done_before - s2.chunks_run)
    if not s2.complete:
        return Outcome(False, total, done, time.time() - t0, omega_star=omega_star)

    stores = stores1 + stores2
    measured = analysis.Measured(
        preset=preset,
        records=tuple(execute.read_split(stores, "evaluation")),
        validation=tuple(validation),
        omega_star=omega_star,
        candidates=cands,
    )
    meta = {
        "checkpoints": config["checkpoints"],
        "weights": sweep_lib.checkpoints_of(policies.values()),
        "device": device["summary"],
        "device_info": device,
        "devices": execute.devices_seen(stores),
        "wall_s": time.time() - t0,
        "command": command or command_line("mjx_cf.reproduce"),
        "flow_mode": flow_mode,
    }
    written = report.write(measured, out, meta, config)
    return Outcome(True, total, total, time.time() - t0, written, omega_star)


def _log_plan(log, phase, planned, stores) -> None:
    for ps, store in zip(planned, stores, strict=True):
        left = len(store.pending_chunks(ps.num_chunks))
        trials = sum(len(u.batch.task_index) for u in ps.units)
        log(f"  {phase} {ps.spec.name}: {len(ps.units)} units, {trials} trials, "
            f"{ps.num_chunks} chunks ({left} to run) — {ps.spec.purpose}")  # fmt: skip
