"""Report stage: ``REPRODUCTION.md``, ``results.json``, tables, figures, trial files.

Layout under the output directory (every file written atomically, ``metrics.io``)::

    REPRODUCTION.md          each claim's verdict line, every table with the paper beside ours
    results.json             config, versions, device(s), seeds, selected omegas, claims, tables
    trials.csv               every evaluation trial; validation_trials.csv the validation ones
    tables/<name>.md|.csv    each table; tables/index.json names each table's kind
    figures/fig4/            omega curves per head (evaluation trials), figures/fig4_validation/
    figures/fig2a/           grasp heatmaps: training / counterfactual / empty instruction
    details/                 the generic sweep report of every evaluation trial (metrics.report)
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mjx_cf.metrics import figures as mf
from mjx_cf.metrics import io as mio
from mjx_cf.metrics import report as mreport
from mjx_cf.metrics import tables as mt
from mjx_cf.reproduce import analysis, claims, paper, tuning
from mjx_cf.reproduce.experiments import VAL_TRIAL_OFFSET
from mjx_cf.reproduce.presets import PRESETS

TABLE_INDEX = "index.json"


@dataclasses.dataclass(frozen=True)
class Section:
    """A report section: its tables (name, kind, table), figures and a paragraph."""

    title: str
    tables: tuple[tuple[str, str, mt.Table], ...]
    figures: tuple[Path, ...] = ()
    text: str = ""


@dataclasses.dataclass(frozen=True)
class Written:
    """What ``write`` produced."""

    markdown: Path
    results_json: Path
    tables: tuple[Path, ...]
    figures: tuple[Path, ...]
    verdicts: tuple[claims.Verdict, ...]


def _figures(m: analysis.Measured, out: Path) -> dict[str, list[Path]]:
    figs: dict[str, list[Path]] = {"fig4": [], "fig4_validation": [], "fig2a": []}
    cf = list(m.preset.cf_suites)
    curve = [r for r in m.records if r["guidance"] in ("va", "none") and r["suite"] in cf]
    figs["fig4"] = mf.plot_omega_curves(curve, out / "figures" / "fig4", suites=cf)
    figs["fig4_validation"] = mf.plot_omega_curves(
        m.validation, out / "figures" / "fig4_validation", suites=cf
    )
    for head in m.preset.heads:
        for scene in m.preset.scenes:
            panels = analysis.fig2a_panels(m, head, scene)
            if panels:
                name = f"grasp_{mf.slug(head)}_{mf.slug(scene)}.png"
                title = f"Grasp positions (x, y), no guidance: {scene}, head={head}"
                figs["fig2a"].append(
                    mf.plot_grasp_panels(panels, out / "figures" / "fig2a" / name, title=title)
                )
    return figs


def sections(m: analysis.Measured, figs: Mapping[str, list[Path]]) -> list[Section]:
    """The report's sections, in paper order."""
    pt = analysis.paired_tables(m)
    w = ", ".join(f"{h}: ω = {m.omega_star[h]:g}" for h in m.preset.heads)
    breakdown = tuple(
        (f"tab8_{mf.slug(t.title.split(': ', 1)[-1])}", "breakdown", t)
        for t in analysis.breakdown_tables(m)
    )
    return [
        Section(
            "Guidance scale selected on the validation trials",
            (("omega_selection", "repro", analysis.validation_table(m)),),
            tuple(figs["fig4_validation"]),
            f"Selected: {w}. Rule: {tuning.RULE}. The evaluation trials never enter the choice."
            + "".join(
                f" For {h}, ω = 1 won: at ω = 1 CAG is the unguided policy (a = a_cond), so its "
                "guided rows below are no guidance up to floating-point rounding and the claims "
                "that compare them are *not tested*; Fig. 4 shows its guidance at every grid ω."
                for h in m.preset.heads
                if claims.untestable(m, h, "none", "va")
            ),
        ),
        Section(
            "Tab. I — vision shortcuts on in-domain tasks",
            (("tab1", "repro", analysis.tab1(m)), ("tab1_paired", "paired", pt["tab1"])),
        ),
        Section("Tab. II — CF-Spatial vs CF-Focused", (("tab2", "repro", analysis.tab2(m)),)),
        Section(
            "Tab. III — LIBERO-CF main table",
            (("tab3", "repro", analysis.tab3(m)), ("tab3_paired", "paired", pt["tab3"])),
        ),
        Section(
            "Tab. IV — ablation R1-R5",
            (("tab4", "repro", analysis.tab4(m)), ("tab4_paired", "paired", pt["tab4"])),
        ),
        Section(
            "Fig. 4 — grounding and success vs omega",
            (("fig4", "repro", analysis.fig4_table(m)),),
            tuple(figs["fig4"]),
        ),
        Section(
            "Fig. 2a — grasp positions by instruction",
            (("fig2a", "repro", analysis.fig2a_table(m)),),
            tuple(figs["fig2a"]),
        ),
        Section(
            "In-domain preservation",
            (
                ("preservation", "repro", analysis.preservation_table(m)),
                ("preservation_paired", "paired", pt["preservation"]),
            ),
        ),
        Section(
            "Tab. VIII format — instructed vs executed, per scene",
            breakdown,
            text="No guidance and CAG-VA at the selected omega; rows = instructed target "
            "(the training task's bowl is the LIBERO-Spatial instruction), columns = the first "
            "object touched; cells successes/attempts as in the paper.",
        ),
    ]


def _deviations(m: analysis.Measured) -> list[str]:
    p = m.preset
    full = PRESETS["full"]
    out = []
    if p.tasks:
        out.append(
            "task subsets: "
            + "; ".join(f"{mt.suite_label(s)} tasks {list(ix)}" for s, ix in p.tasks)
        )
    if p.max_steps is not None:
        out.append(f"horizon capped at {p.max_steps} control steps (protocol: 220-520)")
    for name, ours, theirs in (
        ("heads", p.heads, full.heads),
        ("CF suites", p.cf_suites, full.cf_suites),
        ("ablation suites", p.ablation_suites, full.ablation_suites),
        ("in-domain suites", p.in_domain_suites, full.in_domain_suites),
    ):
        if tuple(ours) != tuple(theirs):
            out.append(f"{name}: {', '.join(ours)} (full preset: {', '.join(theirs)})")
    if p.trials != 50:
        out.append(f"{p.trials} trial(s) per task (paper: 50)")
    if len(p.omega_grid) < 8:
        out.append(f"omega grid {list(p.omega_grid_sorted)} (full preset: 9 points in 0..4)")
    return out


def _chunk_devices(meta: Mapping[str, Any]) -> str:
    """' (this command); the trials ran on: ...' when the chunks name other devices."""
    seen = list(meta.get("devices", []))
    if not seen or seen == [meta["device"]]:
        return ""
    return f" (this command); the trials ran on: {', '.join(seen)}"


def _flow_mode_lines(p, meta: Mapping[str, Any]) -> list[str]:
    """How CAG mixed the flow head's branches (a paragraph), when the preset runs that head."""
    if "flow" not in p.heads:
        return []
    mode = meta.get("flow_mode", "final")
    how = {
        "final": "the two branches' final action chunks, as the original code does",
        "velocity": "the two branches' velocities at every integration step",
    }[mode]
    return [f"Flow head's CAG (`--flow-mode {mode}`): it mixes {how}.", ""]


def markdown(
    m: analysis.Measured,
    secs: Sequence[Section],
    verdicts: Sequence[claims.Verdict],
    meta: Mapping[str, Any],
    out: Path,
) -> str:
    """The text of REPRODUCTION.md."""
    t = claims.tally(verdicts)
    p = m.preset
    lines = [
        f"# Reproducing the paper's findings with mjx_cf (preset `{p.name}`)",
        "",
        f"Checkpoints: {meta['checkpoints']}. Device: {meta['device']}"
        + _chunk_devices(meta)
        + ". "
        f"{len(m.records)} evaluation trials + {len(m.validation)} validation trials "
        f"({m.num_invalid} invalid, left out); wall time of the last command "
        f"{meta['wall_s']:.0f} s. Command: `{meta['command']}`.",
        "",
        *_flow_mode_lines(p, meta),
        f"Seeds: base seed {p.seed}; a trial's rng is (seed, task index, trial number). "
        f"Evaluation trials are numbered 0..{p.trials - 1}; the omega of every guided row was "
        f"chosen on separate validation trials numbered from {VAL_TRIAL_OFFSET} "
        "(other initial states, other policy noise), never on the evaluation seeds.",
        "",
        "Paper numbers sit beside ours: for the L1 head the paper's OpenVLA-OFT (L1-regression "
        "action head), for the flow head its π0.5 (flow-matching action expert); Tab. IV exists "
        "only for π0.5. Our cells: rate [Wilson 95% interval]; paired cells: exact McNemar vs "
        "no guidance on the same (suite, task, trial).",
        "",
        "## Verdicts",
        "",
        f"{claims.tally_text(t)} (of {len(verdicts)} claim checks). Rules: "
        + "; ".join(f"*{k}*: {v}" for k, v in claims.RULES.items())
        + f"; *{claims.NOT_TESTED}*: {claims.NOT_TESTED_RULE}.",
        "",
    ]
    lines += [f"- {v.line()}" for v in verdicts]
    dev = _deviations(m)
    if dev:
        lines += ["", "Preset deviations from the paper's protocol: " + "; ".join(dev) + "."]
    for sec in secs:
        lines += ["", f"## {sec.title}", ""]
        if sec.text:
            lines += [sec.text, ""]
        for _, _, table in sec.tables:
            lines += [table.to_markdown(heading="####")]
        for f in sec.figures:
            lines += [f"![{f.stem}]({f.relative_to(out).as_posix()})"]
    lines += [
        "",
        "## Files",
        "",
        "`results.json` (config, versions, device, seeds, selected omegas, claims), "
        "`trials.csv` / `validation_trials.csv` (every trial), `tables/` (each table as .md and "
        ".csv, kinds in `tables/index.json`), `figures/`, `details/report.md` (every evaluation "
        "row, e.g. all grid omegas), `sweeps/` (the resumable chunk stores).",
    ]
    return "\n".join(lines).rstrip() + "\n"


def write(
    m: analysis.Measured, out: Path, meta: Mapping[str, Any], config: Mapping[str, Any]
) -> Written:
    """Writes every output file of a complete reproduction.

    Args:
        m: the measured records and selection.
        out: the output directory.
        meta: ``checkpoints``, ``device`` (summary line), ``devices`` (every device seen in the
            chunk files), ``wall_s``, ``command``.
        config: the run configuration (stored in results.json).
    """
    out = Path(out)
    verdicts = claims.evaluate_claims(m)
    figs = _figures(m, out)
    secs = sections(m, figs)
    table_paths, index = [], []
    for sec in secs:
        for name, kind, table in sec.tables:
            table_paths.append(
                mio.atomic_write_text(out / "tables" / f"{name}.md", table.to_markdown())
            )
            table_paths.append(
                mio.atomic_write_text(out / "tables" / f"{name}.csv", table.to_csv())
            )
            index.append({"name": name, "kind": kind, "title": table.title, "section": sec.title})
    table_paths.append(mio.write_json(out / "tables" / TABLE_INDEX, index))
    mio.write_trials_csv(out / "trials.csv", m.records)
    mio.write_trials_csv(out / "validation_trials.csv", m.validation)
    mreport.write_report(
        m.records, out / "details", config=config, seeds={"base_seed": m.preset.seed},
        device=meta.get("device_info"), title="mjx_cf.reproduce: every evaluation trial",
        max_heatmaps=6,
    )  # fmt: skip
    results = mio.write_results_json(
        out / "results.json",
        config=config,
        seeds={
            "base_seed": m.preset.seed,
            "evaluation_trials": [0, m.preset.trials - 1],
            "validation_trials": [VAL_TRIAL_OFFSET, VAL_TRIAL_OFFSET + m.preset.val_trials - 1],
            "trial_rng": "jax.random.fold_in(fold_in(PRNGKey(base_seed), task index), trial)",
        },
        summary={
            name: {
                "title": table.title,
                "columns": list(table.columns),
                "rows": [list(r) for r in table.rows],
            }
            for sec in secs
            for name, _, table in sec.tables
        },
        device=meta.get("device_info"),
        extra={
            "omega_selected": dict(m.omega_star),
            "omega_selection_rule": tuning.RULE,
            "omega_paper": dict(paper.GUIDANCE_SCALE),
            "claims": claims.as_json(verdicts),
            "claim_rules": dict(claims.RULES),
            "tally": claims.tally(verdicts),
            "devices_seen": list(meta.get("devices", [])),
            "num_trials": len(m.records),
            "num_validation_trials": len(m.validation),
            "num_invalid": m.num_invalid,
            "wall_s": meta["wall_s"],
            "command": meta["command"],
            "weights": meta.get("weights", {}),
        },
    )
    text = markdown(m, secs, verdicts, meta, out)
    md = mio.atomic_write_text(out / "REPRODUCTION.md", text)
    all_figs = tuple(p for v in figs.values() for p in v)
    return Written(md, results, tuple(table_paths), all_figs, tuple(verdicts))


def read_index(out: Path) -> list[dict]:
    """``tables/index.json`` of a written reproduction."""
    return json.loads((Path(out) / "tables" / TABLE_INDEX).read_text(encoding="utf-8"))
