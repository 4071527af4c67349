"""Named presets of ``python -m mjx_cf.reproduce``: small frozen dataclasses, nothing else.

``tiny`` is for tests (a handful of trials, a capped horizon), ``quick`` fits a 2-core CPU with
the bundled checkpoints, ``full`` is the paper's protocol for the GPU (all suites, 50 trials per
task, both heads, R1-R5, a 9-point omega grid), run as several resumable commands.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from typing import Any

from mjx_cf.guidance.cag import HEADS
from mjx_cf.scenes.registry import CF_SUITES, IN_DOMAIN_SUITES

# validation trials are numbered from here (evaluation trials from 0): disjoint rng streams
VAL_TRIAL_OFFSET = 10_000


class PresetError(ValueError):
    """An unknown preset name or an inconsistent preset (message names the fix)."""


@dataclasses.dataclass(frozen=True)
class Preset:
    """What one reproduction runs.

    Attributes:
        name: preset name.
        heads: policy heads (``l1``, ``flow``).
        cf_suites: counterfactual suites of Tab. III, Fig. 4 and the omega selection.
        ablation_suites: suites of Tab. IV (R1-R5); a subset of ``cf_suites``.
        in_domain_suites: LIBERO suites of Tab. I and of the in-domain preservation check.
        in_domain_guidance: CAG variants run on the in-domain suites (preservation).
        omega_grid: guidance scales of Fig. 4 and of the validation sweep that picks omega.
        trials: evaluation trials per task.
        val_trials: validation trials per task (omega selection only).
        seed: base seed (evaluation trials are numbered from 0, validation trials from
            ``VAL_TRIAL_OFFSET``: disjoint rng streams, see ``experiments``).
        tasks: ``((suite, (task index, ...)), ...)`` to run a subset of a suite's tasks
            (a suite not listed runs all its tasks).
        max_steps: horizon cap (None: each suite's protocol horizon).
        chunk_size: trials per chunk file at most; chunks of one shape share one compile.
        chunk_overhead_trials: the fixed cost of running one chunk, in trials: a chunk of s
            trials is taken to cost as much as ``s + chunk_overhead_trials`` (its control step
            has a floor whatever the batch). Each topology bucket's chunk size then minimises
            the bucket's padded cost (``experiments.chunk_sizes``); smaller units of the bucket
            pad to it. 0: each bucket runs chunks of its smallest unit (no padding; right where
            the cost is the trials, a CPU).
        scenes: layouts shown in Fig. 2a and the Tab. VIII breakdown.
        replan: actions executed per policy chunk (as ``python -m mjx_cf.sweep``).
        wait_steps: no-op steps before the policy acts (LIBERO-CF's reference: 10).
    """

    name: str
    heads: tuple[str, ...]
    cf_suites: tuple[str, ...]
    ablation_suites: tuple[str, ...]
    in_domain_suites: tuple[str, ...]
    in_domain_guidance: tuple[str, ...]
    omega_grid: tuple[float, ...]
    trials: int
    val_trials: int
    seed: int = 7
    tasks: tuple[tuple[str, tuple[int, ...]], ...] = ()
    max_steps: int | None = None
    chunk_size: int = 512
    chunk_overhead_trials: int = 0
    scenes: tuple[str, ...] = ("libero_spatial/0", "libero_spatial/6", "libero_spatial/9")
    replan: int = 4
    wait_steps: int = 10

    def __post_init__(self):
        problems = []
        if not set(self.heads) <= set(HEADS) or not self.heads:
            problems.append(f"heads {self.heads} must be a non-empty subset of {HEADS}")
        if "libero_cf_spatial" not in self.cf_suites:
            problems.append("cf_suites must include libero_cf_spatial (Tab. II, Fig. 2a)")
        if (
            not set(self.cf_suites) <= set(CF_SUITES)
            or "libero_cf_spatial_focused" in self.cf_suites
        ):
            problems.append(f"cf_suites {self.cf_suites} must be CF suites other than CF-Focused")
        if not set(self.ablation_suites) <= set(self.cf_suites):
            problems.append(f"ablation_suites {self.ablation_suites} must be among cf_suites")
        if "libero_spatial" not in self.in_domain_suites:
            problems.append("in_domain_suites must include libero_spatial (Fig. 2a)")
        if not set(self.in_domain_suites) <= set(IN_DOMAIN_SUITES):
            problems.append(f"in_domain_suites {self.in_domain_suites} must be in-domain suites")
        if not set(self.in_domain_guidance) <= {"tf", "va"} or "va" not in self.in_domain_guidance:
            problems.append("in_domain_guidance must contain 'va' (and may add 'tf')")
        if not self.omega_grid or any(w < 0 for w in self.omega_grid):
            problems.append("omega_grid must be a non-empty tuple of values >= 0")
        if min(self.trials, self.val_trials, self.chunk_size, self.replan) < 1:
            problems.append("trials, val_trials, chunk_size and replan must be >= 1")
        if self.wait_steps < 0 or self.chunk_overhead_trials < 0:
            problems.append("wait_steps and chunk_overhead_trials must be >= 0")
        if self.trials > VAL_TRIAL_OFFSET:
            problems.append(f"trials must be <= {VAL_TRIAL_OFFSET} (validation trial numbers)")
        if self.max_steps is not None and self.max_steps < 1:
            problems.append("max_steps must be >= 1 or None")
        if problems:
            raise PresetError(f"preset {self.name!r}: " + "; ".join(problems) + ".")

    @property
    def omega_grid_sorted(self) -> tuple[float, ...]:
        return tuple(sorted(set(float(w) for w in self.omega_grid)))

    def task_indices(self, suite: str) -> tuple[int, ...] | None:
        """Task indices of ``suite`` to run, None for all."""
        return dict(self.tasks).get(suite)

    def config(self) -> dict[str, Any]:
        """JSON-able description (stored in the run directory and compared on --resume)."""
        out = dataclasses.asdict(self)
        out["tasks"] = {s: list(ix) for s, ix in self.tasks}
        return out


_SPATIAL = ("libero_cf_spatial",)

# the one topology bucket of CF-Spatial, CF-Focused and LIBERO-Spatial, the L1 head, 1 trial per task
_SPATIAL_FAMILY = dict(
    heads=("l1",),
    cf_suites=_SPATIAL,
    ablation_suites=_SPATIAL,
    in_domain_suites=("libero_spatial",),
    in_domain_guidance=("va",),
    omega_grid=(1.5, 3.0),
    trials=1,
    val_trials=1,
)

PRESETS: Mapping[str, Preset] = {
    # tests: one scene (libero_spatial/0: its training task, two CF tasks), a 40-step horizon
    "tiny": Preset(
        name="tiny",
        **_SPATIAL_FAMILY,
        tasks=(
            ("libero_cf_spatial", (0, 14)),
            ("libero_cf_spatial_focused", (0, 14)),
            ("libero_spatial", (0,)),
        ),
        max_steps=40,
        chunk_size=1,
        scenes=("libero_spatial/0",),
    ),
    # 2 CPU cores, the bundled checkpoints, the LIBERO-Spatial family
    "quick": Preset(name="quick", **_SPATIAL_FAMILY, chunk_size=10),
    # the paper's protocol on a GPU
    "full": Preset(
        name="full",
        heads=HEADS,
        cf_suites=("libero_cf_spatial", "libero_cf_object", "libero_cf_long", "libero_cf_ood"),
        ablation_suites=("libero_cf_spatial", "libero_cf_long"),
        in_domain_suites=IN_DOMAIN_SUITES,
        in_domain_guidance=("tf", "va"),
        omega_grid=(0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0),
        trials=50,
        val_trials=10,
        chunk_size=2000,
        # MuJoCo Warp on an H200 (2026-12-20, benchmarks/README.md, suite_throughput): a control
        # step of the policy in the loop took 7.4-9.6 ms at 10-100 trials and 17-21 ms at
        # 1,050-1,700 trials, ~8 us per trial over a ~8 ms floor: the floor is ~1,000 trials
        chunk_overhead_trials=1000,
    ),
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``.

    Raises:
        PresetError: unknown name, with the closest match and the known names.
    """
    if name in PRESETS:
        return PRESETS[name]
    close = difflib.get_close_matches(str(name), list(PRESETS), n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise PresetError(f"Unknown preset {name!r}.{hint} Choose one of: {', '.join(PRESETS)}.")


def with_heads(preset: Preset, heads: str | None) -> Preset:
    """``preset`` running only ``heads`` (comma separated, e.g. ``"flow"``); None: as it is.

    Raises:
        PresetError: an unknown head name, or none.
    """
    if heads is None:
        return preset
    names = tuple(dict.fromkeys(h.strip() for h in heads.split(",") if h.strip()))
    unknown = [h for h in names if h not in HEADS]
    if unknown or not names:
        raise PresetError(f"--heads {heads!r}: choose among {', '.join(HEADS)} (comma separated).")
    return dataclasses.replace(preset, heads=names)
