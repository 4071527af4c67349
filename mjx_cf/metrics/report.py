"""One call from trial records to a report directory: tables, figures, results.json, report.md.

Layout written under ``out_dir`` (every file atomically)::

    report.md            the tables inline, figure links relative to it
    results.json         config, seeds, versions, device, per-group summary
    trials.csv           every trial record (optional)
    tables/*.md, *.csv   Tab. III, in-domain, McNemar, Tab. VIII confusion
    figures/*.png        omega curves, grasp heatmaps
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mjx_cf.metrics.figures import plot_grasp_heatmaps, plot_omega_curves
from mjx_cf.metrics.io import (
    atomic_write_text,
    normalize_records,
    to_jsonable,
    write_results_json,
    write_trials_csv,
)
from mjx_cf.metrics.tables import (
    Table,
    cf_table,
    confusion_tables,
    in_domain_table,
    mcnemar_table,
    subgoal_table,
    summarize,
)


@dataclasses.dataclass(frozen=True)
class Report:
    """Paths written by ``write_report``."""

    markdown: Path
    results_json: Path
    trials_csv: Path | None
    tables: tuple[Path, ...]
    figures: tuple[Path, ...]


def _write_table(table: Table, tables_dir: Path, name: str) -> list[Path]:
    return [
        atomic_write_text(tables_dir / f"{name}.md", table.to_markdown()),
        atomic_write_text(tables_dir / f"{name}.csv", table.to_csv()),
    ]


def write_report(
    records: Iterable[Mapping[str, Any]],
    out_dir: str | os.PathLike,
    *,
    config: Mapping[str, Any] | None = None,
    seeds: Any = None,
    device: Mapping[str, Any] | None = None,
    title: str = "LIBERO-CF evaluation",
    confidence: float = 0.95,
    max_heatmaps: int = 12,
    write_trials: bool = True,
) -> Report:
    """Writes the full report for a list of trial records.

    Args:
        records: trial records (DESIGN.md "Trial record", optional ``head``/``scene``/
            ``target_name``).
        out_dir: report directory (created).
        config: the run configuration, stored in results.json and shown in report.md.
        seeds: seeds used, stored in results.json.
        device: description of the machine that ran the trials (see ``io.describe_device``);
            ``None`` describes this process's devices.
        title: report heading.
        confidence: interval coverage for every table and figure.
        max_heatmaps: cap on grasp-heatmap figures.
        write_trials: also write ``trials.csv``.

    Returns:
        The ``Report`` with every path written.
    """
    out = Path(out_dir)
    recs = normalize_records(records)
    tables_dir, fig_dir = out / "tables", out / "figures"
    main = [
        ("cf", cf_table(recs, confidence=confidence)),
        ("in_domain", in_domain_table(recs, confidence=confidence)),
        ("subgoals", subgoal_table(recs, confidence=confidence)),
        ("mcnemar", mcnemar_table(recs)),
    ]
    confusion = confusion_tables(recs)
    table_paths: list[Path] = []
    for name, table in main:
        table_paths += _write_table(table, tables_dir, name)
    confusion_md = "\n".join(t.to_markdown() for t in confusion)
    table_paths.append(atomic_write_text(tables_dir / "confusion.md", confusion_md or "(none)\n"))
    omega_figs = plot_omega_curves(recs, fig_dir, confidence=confidence)
    grasp_figs, skipped = plot_grasp_heatmaps(recs, fig_dir, max_figures=max_heatmaps)

    trials_csv = write_trials_csv(out / "trials.csv", recs) if write_trials else None
    results = write_results_json(
        out / "results.json",
        config=config or {},
        seeds=seeds,
        summary=summarize(recs, confidence),
        device=device,
        extra={"num_trials": len(recs), "num_invalid": sum(r["invalid"] for r in recs)},
    )

    def link(p: Path) -> str:
        return p.relative_to(out).as_posix()

    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    md = [f"# {title}", "", f"{len(recs)} trials; generated {now}; details in "]
    md[-1] += f"[results.json]({link(results)})" + (
        f", trials in [trials.csv]({link(trials_csv)})." if trials_csv else "."
    )
    if config:
        md += [
            "",
            "## Configuration",
            "",
            "```json",
            json.dumps(to_jsonable(config), indent=2),
            "```",
        ]
    sections = {
        "cf": "Counterfactual suites",
        "in_domain": "In-domain suites",
        "subgoals": "Multi-step tasks",
        "mcnemar": "Paired comparisons",
    }
    for name, table in main:
        if table.rows:
            md += ["", f"## {sections[name]}", "", table.to_markdown(heading="")]
    if omega_figs:
        md += ["", "## Guidance scale", ""]
        md += [f"![{p.stem}]({link(p)})" for p in omega_figs]
    if confusion:
        md += ["", "## Instructed vs executed (Tab. VIII layout)", ""]
        md += [t.to_markdown(heading="####") for t in confusion]
    if grasp_figs:
        md += ["", "## Grasp positions", ""]
        md += [f"![{p.stem}]({link(p)})" for p in grasp_figs]
        if skipped:
            md.append(
                f"\n*{skipped} more heatmap group(s) not drawn (max_heatmaps={max_heatmaps}).*"
            )
    markdown = atomic_write_text(out / "report.md", "\n".join(md).rstrip() + "\n")
    return Report(markdown, results, trials_csv, tuple(table_paths), tuple(omega_figs + grasp_figs))
