"""Plan stage: a preset -> the sweeps that feed every table and figure, as sweep-library units.

Two phases. Phase 1 needs no tuned value: the omega-independent variants and the VA omega grid,
on the evaluation trials (Fig. 4, the VA rows of Tab. III/IV at the selected omega) and on the
*validation* trials. Phase 2 runs the remaining guided variants at the omega selected per head on
the validation trials (``tuning.select_omega``): nothing is tuned on the evaluation seeds.

Seeds: a trial's rng is ``runner.trial_rng(seed, task index, trial number)``. Evaluation trials
are numbered ``0 .. trials-1``, validation trials from ``VAL_TRIAL_OFFSET``: disjoint rng streams
(other initial states, other policy noise) under the same base seed. ``split_of`` tells them
apart in the records.

Compiles: every unit is a *view* of one canonical ``TrialBatch`` per topology bucket that holds
all the preset's tasks of the bucket (``make_view`` changes only which trials run), so units of
one head and program (single-branch: none / vision_only / language_only; two-branch) lower to one program
(compiled once, then read from JAX's persistent compilation cache), and units that run the same
trials share one view object, hence one compiled evaluator inside ``evaluate.sweep.run``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_cf.evaluate import sweep as sweep_lib
from mjx_cf.evaluate.runner import TrialBatch, make_trials
from mjx_cf.guidance.cag import SINGLE_BRANCH_VARIANTS
from mjx_cf.reproduce.presets import VAL_TRIAL_OFFSET, Preset
from mjx_cf.scenes.registry import TaskSpec, get_suite

FOCUSED = "libero_cf_spatial_focused"
TAB1_GUIDANCE = ("none", "vision_only", "language_only")
ABLATION_GUIDANCE = ("dropout", "va_lora")  # R2, R4; R1 / R3 / R5 come from other sweeps
SPLITS = ("evaluation", "validation")


def split_of(trial_number: int) -> str:
    """``'validation'`` for trial numbers from ``VAL_TRIAL_OFFSET``, else ``'evaluation'``."""
    return "validation" if trial_number >= VAL_TRIAL_OFFSET else "evaluation"


@dataclasses.dataclass(frozen=True)
class Spec:
    """One sweep (one chunk store): per head, each (guidance, suites) run x trial x omega.

    Attributes:
        name: directory under ``<out>/sweeps/``.
        heads: policy heads.
        runs: ``((guidance, suites), ...)``; single-branch variants run once at omega 1.0.
        omegas: guidance scales of the guided variants.
        trials: trial numbers run for every task.
        purpose: the tables and figures it feeds (shown in the log).
    """

    name: str
    heads: tuple[str, ...]
    runs: tuple[tuple[str, tuple[str, ...]], ...]
    omegas: tuple[float, ...]
    trials: tuple[int, ...]
    purpose: str

    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "heads": list(self.heads),
            "runs": [[g, list(s)] for g, s in self.runs],
            "omegas": list(self.omegas),
            "trials": [self.trials[0], self.trials[-1], len(self.trials)],
        }


def evaluation_trials(preset: Preset) -> tuple[int, ...]:
    return tuple(range(preset.trials))


def validation_trials(preset: Preset) -> tuple[int, ...]:
    return tuple(range(VAL_TRIAL_OFFSET, VAL_TRIAL_OFFSET + preset.val_trials))


def phase1_specs(preset: Preset) -> list[Spec]:
    """The sweeps that need no tuned omega (the grid first: phase 2 waits for its validation)."""
    cf = tuple(preset.cf_suites)
    ind = tuple(preset.in_domain_suites)
    ev = evaluation_trials(preset)
    return [
        Spec("va_grid", preset.heads, (("va", cf),), preset.omega_grid_sorted,
             validation_trials(preset) + ev,
             "omega selection (validation trials); Fig. 4, Tab. III VA, Tab. IV R5"),
        Spec("single_branch", preset.heads,
             (("none", (*cf, FOCUSED, *ind)), ("vision_only", ind), ("language_only", ind)),
             (1.0,), ev, "Tab. I, II, III/IV (no guidance), Fig. 2a, Tab. VIII, preservation"),
    ]  # fmt: skip


def phase2_specs(preset: Preset, omega_star: Mapping[str, float]) -> list[Spec]:
    """The sweeps at the omega selected per head on the validation trials."""
    abl = tuple(preset.ablation_suites)
    ind = tuple(preset.in_domain_suites)
    runs = (
        ("tf", tuple(preset.cf_suites)),
        *((g, abl) for g in ABLATION_GUIDANCE),
        *((g, ind) for g in preset.in_domain_guidance),
    )
    return [
        Spec(f"cag_{head}", (head,), runs, (float(omega_star[head]),), evaluation_trials(preset),
             "Tab. III TF, Tab. IV R2-R4, in-domain preservation")
        for head in preset.heads
    ]  # fmt: skip


def preset_tasks(preset: Preset, suites: Sequence[str]) -> list[TaskSpec]:
    """The tasks a preset runs of ``suites`` (its task subsets applied)."""
    out = []
    for suite in suites:
        keep = preset.task_indices(suite)
        out += [t for t in get_suite(suite) if keep is None or t.index in keep]
    return out


def all_suites(preset: Preset) -> tuple[str, ...]:
    """Every suite the preset touches, in a fixed order."""
    return tuple(dict.fromkeys((*preset.cf_suites, FOCUSED, *preset.in_domain_suites)))


def canonical_batches(preset: Preset) -> list[TrialBatch]:
    """One TrialBatch per topology bucket holding every task of the preset (the program constants)."""
    return make_trials(preset_tasks(preset, all_suites(preset)), 1, [1.0])


def make_view(
    batch: TrialBatch, keep: Sequence[int], trials: Sequence[int], omegas: Sequence[float]
) -> TrialBatch:
    """The trials (task in ``keep`` x trial number x omega, omega fastest) of a canonical batch.

    Only ``task_index``, ``trial`` and ``omega`` change: the tasks, their params and tokens (the
    compiled program's constants) stay those of ``batch``. Tasks run shortest horizon first (in
    ``keep`` order among equals), so a chunk holds trials of one horizon where it can: the
    early-exit loop stops a chunk at its trials' longest horizon.
    """
    keep = sorted(keep, key=lambda i: (batch.tasks[i].max_steps, keep.index(i)))
    nt, no = len(keep), len(omegas)
    return dataclasses.replace(
        batch,
        task_index=np.repeat(np.asarray(keep, np.int32), len(trials) * no),
        trial=np.tile(np.repeat(np.asarray(trials, np.int32), no), nt),
        omega=np.tile(np.asarray(omegas, np.float32), nt * len(trials)),
    )


def checkpoint_paths(
    checkpoint_dir: str | None, head: str, variant: str
) -> tuple[str | None, str | None]:
    """(policy, prior) of ``sweep.policies_for`` from a directory laid out like the bundled one
    (``vla_l1``, ``vla_dropout_l1``, ``va_l1``, ``va_lora_l1``, ...); (None, None): bundled."""
    if checkpoint_dir is None:
        return None, None
    root = Path(checkpoint_dir)
    role = "vla_dropout" if variant == "dropout" else "vla"
    policy = str(root / sweep_lib.BUNDLED[role].format(head=head))
    prior = None
    if variant in ("va", "va_lora"):
        prior = str(root / sweep_lib.BUNDLED[variant].format(head=head))
    return policy, prior


def load_policies(preset: Preset, checkpoint_dir: str | None) -> dict[tuple[str, str], tuple]:
    """(cond, uncond) per (head, variant) of every variant the preset runs.

    Raises:
        sweep.PolicyLoadError: a checkpoint is missing or does not fit.
    """
    variants = (*TAB1_GUIDANCE, "tf", "va", *ABLATION_GUIDANCE)
    out = {}
    for head in preset.heads:
        for g in variants:
            policy, prior = checkpoint_paths(checkpoint_dir, head, g)
            out[(head, g)] = sweep_lib.policies_for(head, g, policy, prior)
    return out


def _unit_sizes(spec: Spec, preset: Preset, batches: Sequence[TrialBatch]):
    """(head, guidance, batch position, keep, omegas, trials in the unit) of a spec's units."""
    for head in spec.heads:
        for g, suites in spec.runs:
            wanted = {(t.suite, t.index) for t in preset_tasks(preset, suites)}
            omegas = (1.0,) if g in SINGLE_BRANCH_VARIANTS else spec.omegas
            for b, batch in enumerate(batches):
                keep = [i for i, t in enumerate(batch.tasks) if (t.suite, t.index) in wanted]
                if keep:
                    yield head, g, b, keep, omegas, len(keep) * len(spec.trials) * len(omegas)


def chunk_sizes(preset: Preset, batches: Sequence[TrialBatch]) -> list[int]:
    """Chunk size per canonical batch (topology bucket), from the trials of its units.

    Every unit of a batch runs chunks of one shape (a smaller unit pads up to it), so units of
    one head and program share one compiled program. With ``preset.chunk_overhead_trials`` 0,
    that shape is the batch's smallest unit (nothing pads); otherwise ``best_chunk_size`` over
    each unit's trial horizons (in ``make_view`` order). Units do not depend on the omega that
    validation selects, so the sizes are fixed from the start (and chunk numbers are stable
    across resumes).
    """
    dummy = {h: 1.0 for h in preset.heads}
    units: list[list[np.ndarray]] = [[] for _ in batches]
    for spec in (*phase1_specs(preset), *phase2_specs(preset, dummy)):
        for *_, b, keep, _om, n in _unit_sizes(spec, preset, batches):
            tasks = batches[b].tasks
            steps = sorted(
                min(tasks[i].max_steps, preset.max_steps or tasks[i].max_steps) for i in keep
            )
            units[b].append(np.repeat(np.asarray(steps) + preset.wait_steps, n // len(keep)))
    return [
        best_chunk_size(us, preset.chunk_size, preset.chunk_overhead_trials)
        if us
        else preset.chunk_size
        for us in units
    ]


def best_chunk_size(units: Sequence[np.ndarray], cap: int, overhead: int) -> int:
    """The chunk size, at most `cap`, for `units` (each: its trials' control steps, in chunk
    order) that all run chunks of that size, the last chunk of each padded.

    A chunk of s trials runs to its longest trial (the early-exit loop) and each of its steps
    costs as much as ``s + overhead`` trials (``Preset.chunk_overhead_trials``), so the bucket
    costs the sum over chunks of ``longest * (s + overhead)``; the size minimising it wins (the
    largest of equals). `overhead` 0: the smallest unit (capped), which pads nothing.
    """
    smallest = min(min(len(u) for u in units), cap)
    if overhead <= 0:
        return smallest
    longest = max(len(u) for u in units)

    def cost(s: int) -> tuple[float, int]:
        steps = sum(float(np.maximum.reduceat(u, np.arange(0, len(u), s)).sum()) for u in units)
        return steps * (s + overhead), -s

    return min(range(1, min(cap, longest) + 1), key=cost)


@dataclasses.dataclass
class PlannedSpec:
    """A spec's units, chunk numbers local to the spec's own chunk store.

    Attributes:
        spec: the sweep.
        units: sweep-library units, in a fixed order.
        chunk_sizes: the chunk size of each unit (that of its bucket, ``chunk_sizes``).
    """

    spec: Spec
    units: list[sweep_lib.Unit]
    chunk_sizes: list[int]

    @property
    def num_chunks(self) -> int:
        return sum(u.num_chunks for u in self.units)


def plan_spec(
    spec: Spec,
    preset: Preset,
    batches: Sequence[TrialBatch],
    sizes: Sequence[int],
    policies: Mapping[tuple[str, str], tuple],
) -> PlannedSpec:
    """The sweep-library units of one spec (fixed order: stable chunk numbers on resume).

    Units that run the same trials share one view object (one evaluator in ``sweep.run``).
    """
    units, unit_sizes, views, next_chunk = [], [], {}, 0
    for head, g, b, keep, omegas, n in _unit_sizes(spec, preset, batches):
        cond, uncond = policies[(head, g)]
        key = (b, tuple(keep), tuple(omegas))
        if key not in views:
            views[key] = make_view(batches[b], keep, spec.trials, omegas)
        num = -(-n // sizes[b])
        units.append(sweep_lib.Unit(head, g, views[key], cond, uncond, next_chunk, num))
        unit_sizes.append(sizes[b])
        next_chunk += num
    return PlannedSpec(spec, units, unit_sizes)
