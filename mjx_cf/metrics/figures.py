"""Figures (PNG via matplotlib's Agg canvas; no pyplot global state, no backend switching).

* ``plot_omega_curves``: grounding and success vs omega per suite, Faithful solid, Biased
  dashed, Wilson bands, the ``none`` baseline as dotted horizontal lines (paper Fig. 5).
* ``plot_grasp_heatmaps``: 2-D histograms of grasp positions (x, y, table frame) per
  instruction, one figure per scene and guidance setting (paper Fig. 3a).
* ``plot_grasp_panels``: the same heatmaps for given, labelled groups of trials in one figure
  (e.g. training / counterfactual / empty instruction on one scene, paper Fig. 2a).
"""

from __future__ import annotations

import math
import os
import re
import textwrap
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from mjx_cf.guidance.cag import SINGLE_BRANCH_VARIANTS
from mjx_cf.metrics.io import save_figure
from mjx_cf.metrics.stats import wilson
from mjx_cf.metrics.tables import (
    METRICS,
    is_cf_suite,
    omega_label,
    order_suites,
    prepare,
    row_sort_key,
    suite_label,
)

SIDES = (("faithful", "-", "tab:blue"), ("biased", "--", "tab:red"))


def slug(text: str) -> str:
    """A file-name-safe version of ``text``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(text)).strip("_") or "x"


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_omega_curves(
    records: Iterable[Mapping[str, Any]],
    out_dir: str | os.PathLike,
    *,
    suites: Sequence[str] | None = None,
    confidence: float = 0.95,
) -> list[Path]:
    """One PNG per (head, guidance) of the omega-dependent variants.

    Args:
        records: trial records.
        out_dir: directory for ``omega_<head>_<guidance>.png``.
        suites: suites as columns (default: the CF suites present, else all suites present).
        confidence: Wilson band coverage.

    Returns:
        The written paths.
    """
    prep = prepare(records)
    present = order_suites(s for g in prep.groups.values() for s in g)
    if suites is None:
        suites = [s for s in present if is_cf_suite(s)] or present
    by_variant: dict[tuple[str, str], list[float]] = defaultdict(list)
    for head, guidance, omega in prep.groups:
        if guidance not in SINGLE_BRANCH_VARIANTS:
            by_variant[(head, guidance)].append(omega)
    paths = []
    for head, guidance in sorted(by_variant, key=lambda k: row_sort_key((*k, 0.0))):
        omegas = sorted(by_variant[(head, guidance)])
        fig = _figure(3.0 * len(suites) + 0.5, 5.6)
        axes = fig.subplots(len(METRICS), len(suites), squeeze=False, sharex=True, sharey=True)
        baseline = prep.groups.get((head, "none", None), {})
        for i, metric in enumerate(METRICS):
            for j, suite in enumerate(suites):
                ax = axes[i][j]
                for side, style, color in SIDES:
                    field = f"{side}_{metric}"
                    xs, ps, los, his = [], [], [], []
                    for w in omegas:
                        recs = prep.groups[(head, guidance, w)].get(suite, [])
                        if recs:
                            p = wilson(sum(r[field] for r in recs), len(recs), confidence)
                            xs.append(w)
                            ps.append(100 * p.p)
                            los.append(100 * p.lo)
                            his.append(100 * p.hi)
                    if xs:
                        ax.plot(
                            xs, ps, style, marker="o", ms=3, color=color, label=side.capitalize()
                        )
                        ax.fill_between(xs, los, his, color=color, alpha=0.15, lw=0)
                    base = baseline.get(suite, [])
                    if base:
                        rate = 100 * np.mean([r[field] for r in base])
                        ax.axhline(rate, color=color, ls=":", lw=1, label=f"{side} (none)")
                ax.set_ylim(-2, 102)
                if i == 0:
                    ax.set_title(suite_label(suite))
                if i == len(METRICS) - 1:
                    ax.set_xlabel("ω")
                if j == 0:
                    ax.set_ylabel(f"{metric.capitalize()} (%)")
                ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=7, loc="best")
        # two lines: one suite's figure is 3.5 in wide, too narrow for the title on one line
        fig.suptitle(
            f"head={head}, guidance={guidance}\n({100 * confidence:g}% Wilson bands)", fontsize=10
        )
        paths.append(save_figure(fig, Path(out_dir) / f"omega_{slug(head)}_{slug(guidance)}.png"))
    return paths


def plot_grasp_heatmaps(
    records: Iterable[Mapping[str, Any]],
    out_dir: str | os.PathLike,
    *,
    max_figures: int = 12,
    bins: int = 20,
) -> tuple[list[Path], int]:
    """Grasp-position heatmaps: one PNG per (scene, head, guidance, omega), a panel per instruction.

    Args:
        records: trial records; trials with a NaN ``grasp_pos`` (no grasp) are skipped.
        out_dir: directory for ``grasp_<scene>_<head>_<guidance>_w<omega>.png``.
        max_figures: at most this many figures (groups in table order).
        bins: histogram bins per axis.

    Returns:
        (written paths, number of groups skipped because of ``max_figures``).
    """
    prep = prepare(records)
    groups: dict[tuple, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for key, by_suite in prep.groups.items():
        for recs in by_suite.values():
            for r in recs:
                xy = r["grasp_pos"][:2]
                if all(math.isfinite(v) for v in xy):
                    scene = r.get("scene", r["suite"])
                    groups[(scene, *key)][r.get("target_name", r["task"])].append(xy)
    keys = sorted(groups, key=lambda k: (k[0], *row_sort_key(k[1:])))
    paths = []
    for scene, head, guidance, omega in keys[:max_figures]:
        panels = groups[(scene, head, guidance, omega)]
        label = omega_label(guidance, omega)
        title = f"Grasp positions (x, y): {scene}\nhead={head}, guidance={guidance}, ω={label}"
        fig = _grasp_figure(sorted(panels.items()), title, bins)
        name = f"grasp_{slug(scene)}_{slug(head)}_{slug(guidance)}_w{slug(label)}.png"
        paths.append(save_figure(fig, Path(out_dir) / name))
    return paths, max(0, len(keys) - max_figures)


def _grasp_figure(panels: Sequence[tuple[str, Sequence]], title: str, bins: int) -> Figure:
    """One heatmap panel per (label, [(x, y), ...]) on shared axis limits."""
    pts = np.array([p for _, v in panels for p in v], dtype=float).reshape(-1, 2)
    if len(pts):
        lo, hi = pts.min(0) - 0.02, pts.max(0) + 0.02
    else:
        lo, hi = np.zeros(2), np.zeros(2)
    pad = np.maximum(0.0, 0.1 - (hi - lo)) / 2  # at least 10 cm wide
    lo, hi = lo - pad, hi + pad
    cols = max(1, min(len(panels), 4))
    rows = max(1, math.ceil(len(panels) / cols))
    fig = _figure(max(3.6, 3.0 * cols), 3.0 * rows + 0.6)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, (instr, xy) in zip(axes.flat, panels, strict=False):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        ax.hist2d(
            xy[:, 0],
            xy[:, 1],
            bins=bins,
            range=[[lo[0], hi[0]], [lo[1], hi[1]]],
            cmap="viridis",
        )
        ax.set_title("\n".join(textwrap.wrap(f"{instr} (n={len(xy)})", 32)), fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_axis_off()
    fig.suptitle(title, fontsize=9)
    return fig


def plot_grasp_panels(
    panels: Mapping[str, Iterable[Mapping[str, Any]]],
    path: str | os.PathLike,
    *,
    title: str,
    bins: int = 20,
) -> Path:
    """One PNG with a grasp-position heatmap per labelled group of trial records, in the given
    order on shared axes (paper Fig. 2a: training, counterfactual and empty instruction on one
    scene). Trials without a grasp (NaN ``grasp_pos``) are left out of their panel.

    Args:
        panels: panel label -> trial records.
        path: the PNG to write.
        title: figure title.
        bins: histogram bins per axis.

    Returns:
        The written path.
    """
    xy = []
    for label, recs in panels.items():
        pts = [tuple(r["grasp_pos"][:2]) for r in recs]
        xy.append((label, [p for p in pts if all(math.isfinite(v) for v in p)]))
    return save_figure(_grasp_figure(xy, title, bins), path)
