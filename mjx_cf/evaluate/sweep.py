"""The guidance-scale sweep as a library: plan -> compiled evaluators -> chunked, resumable records.

A *unit* of work is (head, guidance variant, trial batch of one bucket and horizon); each unit's
trials (tasks x trials x omega, omega traced) run through ONE compiled program in fixed-size
chunks. Single-branch variants (`none`, `vision_only`, `language_only`) ignore omega and run once
(omega recorded as 1.0). Chunks are numbered globally in plan order, so `--resume` re-runs only
the chunks without a complete file.

Compiles: the two-branch variants (tf, dropout, va_lora, va) are one program — two parameter sets
of one architecture stacked and vmapped with ``[instruction, null]`` (tf and dropout stack the VLA
with itself, which is exactly the training-free branch pair) — so they share one compiled
evaluator per (bucket, head) and differ only in the params passed to it. The single-branch
variants are one program too: the VLA with a traced modality mask (``guidance.MODALITIES``)
passed beside its params. A sweep compiles once per bucket x head x {single-branch, two-branch}.

Across sweeps of one process (a notebook, a test session, a killed run resumed in the same
interpreter), a ``ProgramCache`` keeps the trial batches and their compiled evaluators: a sweep
with the same trials and protocol compiles nothing.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import numpy as np

from mjx_cf.env import warp_backend
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.evaluate.runner import Evaluator, TrialBatch, make_trials, records
from mjx_cf.guidance.cag import (
    PRIOR_VARIANTS,
    SAME_PARAMS_VARIANTS,
    SINGLE_BRANCH_VARIANTS,
    GuidanceConfig,
    make_guided_apply,
    modality_mask,
    stack_params,
)
from mjx_cf.guidance.schedules import ScheduleParams
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies import model as model_lib
from mjx_cf.policies import tokenizer
from mjx_cf.scenes.registry import get_suite

CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"
# which bundled checkpoint serves which role, per head
BUNDLED = {
    "vla": "vla_{head}",
    "vla_dropout": "vla_dropout_{head}",
    "va": "va_{head}",
    "va_lora": "va_lora_{head}",
}


class PolicyLoadError(ValueError):
    """A checkpoint is missing or does not fit (message names what was expected and found)."""


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    name: str
    path: str
    config: model_lib.ModelConfig
    graphdef: object
    params: object
    # what identifies the weights in a results file: step, stored dtype, the checksum recorded
    # when they were saved
    identity: dict = dataclasses.field(default_factory=dict)


@functools.cache
def _load(path: str) -> LoadedPolicy:
    p = Path(path)
    if not p.exists():
        raise PolicyLoadError(f"checkpoint {path} does not exist")
    try:
        config, graphdef, params = ckpt.load_policy(p)
        _, step, meta = ckpt.read_metadata(p)
    except ckpt.CheckpointError as e:
        raise PolicyLoadError(f"checkpoint {path}: {e}") from None
    identity = {
        "step": step,
        "stored_dtype": meta.get("stored_dtype", "float32"),
        "checksum": meta.get("checksums", {}).get("policy"),
    }
    if "lora_base" in meta:  # adapters over another export: name it too
        identity["lora_base"] = meta["lora_base"]
    return LoadedPolicy(p.name, str(p), config, graphdef, params, identity)


def checkpoints_of(pairs) -> dict[str, dict]:
    """Each checkpoint of some (cond, uncond or None) pairs, by path, with its identity."""
    return {p.path: p.identity for pair in pairs for p in pair if p is not None}


def bundled_path(role: str, head: str) -> str:
    return str(CHECKPOINT_DIR / BUNDLED[role].format(head=head))


def policies_for(
    head: str, variant: str, policy: str | None, prior: str | None
) -> tuple[LoadedPolicy, LoadedPolicy | None]:
    """(conditional policy, unconditional prior or None) for one head and guidance variant."""
    role = "vla_dropout" if variant == "dropout" else "vla"
    cond = _load(policy or bundled_path(role, head))
    uncond = None
    if variant in ("va", "va_lora"):
        uncond = _load(prior or bundled_path(variant, head))
        a = jax.tree.structure(cond.params)
        b = jax.tree.structure(uncond.params)
        if a != b:
            raise PolicyLoadError(
                f"prior {uncond.path} does not share the policy's architecture ({cond.path}); "
                "train the prior with the same model config (a VA is the VLA's architecture with language off)"
            )
    for p in (cond, uncond):
        if p is not None and p.config.head != head:
            raise PolicyLoadError(
                f"checkpoint {p.path} has head {p.config.head!r}, but --head asks for {head!r}"
            )
    return cond, uncond


@dataclasses.dataclass
class Unit:
    head: str
    guidance: str
    batch: TrialBatch
    cond: LoadedPolicy
    uncond: LoadedPolicy | None
    first_chunk: int
    num_chunks: int


class ProgramCache:
    """Trial batches and their compiled evaluators, kept across the sweeps of one process.

    ``plan(..., cache=c)`` takes its batches from `c` (the same tasks, trials per task and
    omegas give the same batch objects) and ``run(..., evaluators=c.evaluators)`` then finds
    their programs compiled. The batches of the `max_trial_sets` most recently used (tasks,
    trials, omegas) are kept (a plan uses one for its single-branch variants, one for the
    two-branch); an older one is dropped with its evaluators."""

    def __init__(self, max_trial_sets: int = 8):
        self.max_trial_sets = max_trial_sets
        self.evaluators: dict = {}
        self._batches: OrderedDict[tuple, list[TrialBatch]] = OrderedDict()

    def trials(self, tasks, trials: int, omegas, pack_below: int = 0) -> list[TrialBatch]:
        """``make_trials(tasks, trials, omegas, pack_below=...)``, or the batches it gave before."""
        key = (tuple(tasks), int(trials), tuple(float(w) for w in omegas), int(pack_below))
        if key in self._batches:
            self._batches.move_to_end(key)
            return self._batches[key]
        batches = self._batches[key] = make_trials(tasks, trials, omegas, pack_below=pack_below)
        while len(self._batches) > self.max_trial_sets:
            _, old = self._batches.popitem(last=False)
            gone = {id(b) for b in old}
            for k in [k for k in self.evaluators if k[0] in gone]:
                del self.evaluators[k]
        return batches


def plan(
    suites: Sequence[str],
    heads: Sequence[str],
    guidance: Sequence[str],
    omegas: Sequence[float],
    trials: int,
    chunk_size: int,
    policy: str | None = None,
    prior: str | None = None,
    cache: ProgramCache | None = None,
    pack_below: int = 0,
) -> list[Unit]:
    """Every unit of a sweep, in a fixed order (so chunk numbers are stable across resumes).
    With `cache`, batches a previous plan built for the same trials are reused (and with them,
    in ``run``, their compiled programs). With `pack_below`, buckets of fewer trials than that
    run packed into unions (``runner.pack_buckets``)."""
    tasks = [t for s in suites for t in get_suite(s)]
    units = []
    next_chunk = 0
    batches: dict[tuple, list[TrialBatch]] = {}  # shared by units: same trials, shared programs
    for head in heads:
        for g in guidance:
            cond, uncond = policies_for(head, g, policy, prior)
            om = (1.0,) if g in SINGLE_BRANCH_VARIANTS else tuple(omegas)
            if om not in batches:
                batches[om] = (
                    cache.trials(tasks, trials, om, pack_below)
                    if cache
                    else make_trials(tasks, trials, om, pack_below=pack_below)
                )
            for batch in batches[om]:
                n = -(-len(batch.task_index) // chunk_size)
                units.append(Unit(head, g, batch, cond, uncond, next_chunk, n))
                next_chunk += n
    return units


TWO_BRANCH_VARIANTS = SAME_PARAMS_VARIANTS + PRIOR_VARIANTS


def truncated_instructions(units: Sequence[Unit]) -> list[str]:
    """One line per instruction that a unit's policy reads cut short (its `max_tokens` ids hold
    half as many words): the suite, the words it never sees, and the fix."""
    seen, lines = set(), []
    for u in units:
        width = u.cond.config.max_tokens
        for task, text in zip(u.batch.tasks, u.batch.instructions, strict=True):
            lost = tokenizer.lost_words(text, width)
            if lost and (text, width) not in seen:
                seen.add((text, width))
                lines.append(
                    f"note: {task.suite} {text!r} is read as its first {width // 2} words "
                    f"(without {' '.join(lost)!r}) by {u.cond.name} (model.max_tokens={width}); "
                    "a policy trained with model.max_tokens=40 reads every registered instruction"
                )
    return lines


def program_of(variant: str) -> str:
    """The compiled program a variant runs on: 'two_branch' or 'single_branch'."""
    return "two_branch" if variant in TWO_BRANCH_VARIANTS else "single_branch"


def single_branch_params(variant: str, params) -> dict:
    """The params a single-branch unit's program takes: the policy's and the variant's f32[2]
    modality mask (traced, so none / vision_only / language_only share the program)."""
    return {"policy": params, "modality": modality_mask(variant)}


def guided_apply_for(
    unit: Unit, flow_mode: str, schedule: str, schedule_params: ScheduleParams | None = None
):
    """(guided_apply, params) of a unit: one fused call per control query.

    Two-branch variants all run as stacked parameter sets (branch 0 = the conditional policy,
    branch 1 = the prior, or the same VLA for tf/dropout) vmapped with [instruction, null],
    beside the schedule's parameters (`schedule_params`, default omega_start 1, not reversed):
    params = {"branches": ..., "schedule": ScheduleParams}, traced, so another omega_start or
    direction runs the same program. Single-branch variants all run as the VLA with the
    modality mask in its params (``single_branch_params``); they take no guidance scale.
    """
    gd = unit.cond.graphdef
    two = unit.guidance in TWO_BRANCH_VARIANTS
    gcfg = GuidanceConfig(
        variant="va" if two else "none",
        head=unit.head,
        flow_mode=flow_mode if unit.head == "flow" else "final",
        schedule=schedule,
        flow_steps=unit.cond.config.flow_steps,
    )

    def apply_fn(params, obs, tokens, rng):
        return model_lib.apply_chunk(gd, params, obs, tokens, rng)

    def encode_fn(params, obs, tokens):
        return model_lib.encode(gd, params, obs, tokens)

    def velocity_fn(params, ctx, x_t, t):
        return model_lib.velocity(gd, params, ctx, x_t, t)

    guided = make_guided_apply(apply_fn, gcfg, encode_fn, velocity_fn)
    if two:
        params = {
            "branches": stack_params(unit.cond.params, (unit.uncond or unit.cond).params),
            "schedule": schedule_params or ScheduleParams.create(),
        }

        def rollout_apply(params, obs, tokens, rng, omega, progress, touched):
            return guided(
                params["branches"], obs, tokens, rng, omega, progress=progress, touched=touched,
                schedule_params=params["schedule"],
            )  # fmt: skip

        return rollout_apply, params

    def single_apply(params, obs, tokens, rng, omega, progress, touched):
        return guided(
            params["policy"], obs, tokens, rng, omega, progress=progress, touched=touched,
            modality=params["modality"],
        )  # fmt: skip

    return single_apply, single_branch_params(unit.guidance, unit.cond.params)


def chunk_shape(chunk_size: int, unit_trials: int, pad: bool = False) -> int:
    """The compiled trial count of a unit's chunks (``run``'s `pad`)."""
    return chunk_size if pad else min(chunk_size, unit_trials)


def _plan_work(
    units, pending, chunk_size, seed, rollout_cfg, flow_mode, schedule, evaluators, impl, pad,
    schedule_params=None,
):  # fmt: skip
    """(work, to_compile) of ``run``: per unit with pending chunks (unit, chunks, evaluator,
    params, chunk shape); and (evaluator, params, shape) of the evaluators built here (added to
    `evaluators`), which need compiling."""
    work, to_compile = [], []
    for unit in units:
        todo = [
            c for c in range(unit.first_chunk, unit.first_chunk + unit.num_chunks) if c in pending
        ]
        if not todo:
            continue
        apply, params = guided_apply_for(unit, flow_mode, schedule, schedule_params)
        size = chunk_shape(chunk_size, len(unit.batch.task_index), pad)
        rcfg = rollout_cfg(unit.batch.max_steps)
        # everything the program depends on but its inputs (params, seed, trials, omega):
        # `evaluators` may be a ProgramCache's, kept across sweeps with other seeds and protocols
        program = (unit.head, program_of(unit.guidance), unit.cond.config, flow_mode, schedule)
        key = (id(unit.batch), *program, impl, rcfg, size)
        ev = evaluators.get(key)
        if ev is None:
            tokens = unit.batch.tokens_for(unit.cond.config)
            ev = Evaluator(
                unit.batch, rcfg, apply, seed=seed, tokens=tokens,
                impl=impl, chunk_size=size, early_exit=True,
            )  # fmt: skip
            evaluators[key] = ev
        if not ev.is_compiled(size) and all(ev is not c[0] for c in to_compile):
            to_compile.append((ev, params, size))  # new, or a kept one whose compile was cut off
        work.append((unit, todo, ev, params, size))
    return work, to_compile


def new_evaluators(
    units: Sequence[Unit],
    pending: set[int],
    chunk_size: int,
    seed: int,
    rollout_cfg: Callable[[int], RolloutConfig],
    evaluators: dict,
    flow_mode: str = "final",
    schedule: str = "constant",
    impl: str = "jax",
    pad: bool = False,
    schedule_params: ScheduleParams | None = None,
) -> list[tuple]:
    """The evaluators ``run`` (same arguments) will need and `evaluators` lacks, built and added
    to it, uncompiled: [(evaluator, params, chunk shape)]. A caller may compile them ahead
    (``Evaluator.compile``, e.g. in a thread while other chunks run) and pass the same
    `evaluators` to ``run``, which then compiles nothing."""
    return _plan_work(
        units, pending, chunk_size, seed, rollout_cfg, flow_mode, schedule, evaluators, impl, pad,
        schedule_params,
    )[1]  # fmt: skip


def run(
    units: Sequence[Unit],
    pending: set[int],
    write_chunk: Callable[[int, list[dict]], None],
    chunk_size: int,
    seed: int,
    rollout_cfg: Callable[[int], RolloutConfig],
    flow_mode: str = "final",
    schedule: str = "constant",
    progress=None,
    compile_workers: int | None = None,
    evaluators: dict | None = None,
    impl: str = "jax",
    compiled: Callable[[], None] | None = None,
    pad: bool = False,
    schedule_params: ScheduleParams | None = None,
) -> dict:
    """Runs the pending chunks of every unit; returns timing stats.

    `evaluators` (a dict the caller keeps) shares compiled programs across calls: units with the
    same batch object, head, program and model config reuse them whatever their parameters (the
    knob study runs every point's policies through one set of programs).

    Every program the pending chunks need is compiled ahead of time in parallel threads
    (`compile_workers`, default: the host's cores, at most 8; XLA compiles release the GIL)
    while the chunks run in plan order, each once its program is built, so a run stopped by a
    time limit has written every chunk it finished; `compiled()`, if given, waits for every
    compile and is called before the first chunk (so a caller timing its chunks can leave the
    compiles out). `impl` is the physics ("jax" or
    "warp", `Env`'s). A unit smaller than `chunk_size` runs one chunk of its own size, or,
    with `pad`, one chunk of `chunk_size` (padded: it shares the program of the bucket's larger
    units, as the reproduction's chunk plans assume). `schedule_params` (a non-constant
    `schedule`'s omega_start and direction) go into the two-branch programs' params, traced.
    """
    stats = {"trials": 0, "control_steps": 0, "seconds": 0.0, "compiles": 0, "reused": 0}
    stats["compile_seconds"] = 0.0
    evaluators = {} if evaluators is None else evaluators
    work, to_compile = _plan_work(
        units, pending, chunk_size, seed, rollout_cfg, flow_mode, schedule, evaluators, impl, pad,
        schedule_params,
    )  # fmt: skip
    start = time.time()
    workers = compile_workers or min(8, os.cpu_count() or 1)
    pool = ThreadPoolExecutor(max(1, min(workers, len(to_compile))))
    building = {id(ev): pool.submit(ev.compile, params, size) for ev, params, size in to_compile}
    ready = [start]  # when each compile ended (appended from the compiling threads)
    for f in building.values():
        f.add_done_callback(lambda _: ready.append(time.time()))
    stats["compiles"] = len(to_compile)
    stats["reused"] = len({id(w[2]) for w in work}) - len(to_compile)  # compiled by an earlier run
    try:  # compiles go on in the threads while the chunks of built programs run
        # every compile is done before the first chunk when the caller times its chunks, and
        # for Warp on a GPU, whose graph captures fail beside a compile
        if compiled is not None or not warp_backend.compiles_may_overlap_runs(impl):
            for f in building.values():
                f.result()
        if compiled is not None:
            compiled()
        for unit, todo, ev, params, size in work:
            if id(ev) in building:  # a chunk is written as soon as its program is built (a run cut
                building[id(ev)].result()  # off by a time limit keeps them), plan order otherwise
            n = len(unit.batch.task_index)
            for c in todo:
                k = c - unit.first_chunk
                sel = np.arange(k * chunk_size, min((k + 1) * chunk_size, n))
                t0 = time.time()
                # one shape per unit
                metrics, ran = ev.run_chunk(params, sel, size, with_steps=True, seed=seed)
                dt = time.time() - t0
                extra = {"head": unit.head, "guidance": unit.guidance}
                recs = records(unit.batch, sel, metrics, extra)
                write_chunk(c, recs)
                steps = len(sel) * ran  # simulated: the loop stops once the chunk's trials are done
                stats["trials"] += len(sel)
                stats["control_steps"] += steps
                stats["seconds"] += dt  # with compiles still running beside it, on a CPU host
                if progress is not None:
                    progress(len(sel), dt)
    finally:  # an error or a kill: the compiles not started yet are dropped, not waited for
        pool.shutdown(wait=False, cancel_futures=True)
    stats["compile_seconds"] = max(ready) - start  # until the last program was ready
    return stats
