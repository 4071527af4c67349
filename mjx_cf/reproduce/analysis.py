"""Analysis stage: trial records -> the paper's tables with our numbers beside the paper's.

Every measured cell is ``'p% [lo, hi]'`` (Wilson 95%, ``metrics.stats``); averages over suites
are unweighted means with ``stats.mean_of_proportions`` (as the paper averages suite rates);
paper cells are the transcribed percentages (``reproduce.paper``); paired cells are exact
McNemar tests (``stats.paired_mcnemar``). Invalid trials are left out and duplicates of
omega-independent variants merged, as everywhere in ``metrics.tables`` (``tables.prepare``).

A table's columns are of one kind each (``column_kind``): labels, trial counts, our rates,
paper rates, or paired tests — so a reader (and the tests) can parse every cell.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from mjx_cf.guidance.cag import SINGLE_BRANCH_VARIANTS
from mjx_cf.metrics import tables as mt
from mjx_cf.metrics.stats import McNemar, Proportion, mean_of_proportions, paired_mcnemar, wilson
from mjx_cf.reproduce import paper
from mjx_cf.reproduce.experiments import FOCUSED, TAB1_GUIDANCE
from mjx_cf.reproduce.presets import Preset
from mjx_cf.reproduce.tuning import Candidate

LABEL_COLUMNS = frozenset(
    "Head|Paper model|Modality|Guidance|Metric|CAG|ω|Strategy|Scene|Instruction type|"
    "Instruction|Selection|Trials".split("|")
)
COUNT_COLUMNS = frozenset({"n"})
CAG_LABEL = {"none": "/", "tf": "TF", "va": "VA"}
PAPER_SUITES_TAB1 = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
PAPER_SUITES_TAB3 = ("libero_cf_spatial", "libero_cf_object", "libero_cf_long", "libero_cf_ood")


def column_kind(name: str) -> str:
    """``'label'``, ``'count'``, ``'paper'``, ``'paired'`` or ``'rate'`` (ours, with interval)."""
    if name in LABEL_COLUMNS:
        return "label"
    if name in COUNT_COLUMNS:
        return "count"
    if name.endswith("paper"):
        return "paper"
    if name.startswith("paired"):
        return "paired"
    return "rate"


def pct(value: float | None) -> str:
    """A paper percentage as printed (``'39.3%'``)."""
    return "n/a" if value is None else f"{value:.1f}%"


def rate(recs: Sequence[Mapping[str, Any]], field: str) -> Proportion:
    """Wilson rate of a boolean record field."""
    return wilson(sum(bool(r[field]) for r in recs), len(recs))


def average(per_suite: Sequence[Sequence[Mapping[str, Any]]], field: str) -> Proportion:
    """Unweighted mean over suites of a boolean field's rate (interval at n_eff)."""
    ks = [sum(bool(r[field]) for r in recs) for recs in per_suite]
    return mean_of_proportions(ks, [len(recs) for recs in per_suite])


def paired(
    base: Iterable[Mapping[str, Any]],
    treat: Iterable[Mapping[str, Any]],
    field: str,
    key=lambda r: (r["suite"], r["task"], r["seed"]),
) -> McNemar:
    """Exact McNemar of ``field`` on the units (default (suite, task, seed)) both sides share."""
    b = {key(r): bool(r[field]) for r in base}
    t = {key(r): bool(r[field]) for r in treat}
    common = sorted(set(b) & set(t))
    return paired_mcnemar([b[k] for k in common], [t[k] for k in common])


def paper_average(values: Mapping[str, Any], suites: Sequence[str], paper_suites: Sequence[str]):
    """The paper's Avg. column when we run its suites, else its mean over the suites we run."""
    if set(suites) == set(paper_suites) and "average" in values:
        return values["average"]
    vals = [values[s] for s in suites if s in values]
    if not vals:
        return None
    if isinstance(vals[0], tuple):
        return tuple(sum(v[i] for v in vals) / len(vals) for i in range(len(vals[0])))
    return sum(vals) / len(vals)


@dataclasses.dataclass(frozen=True)
class Measured:
    """Everything the tables and claims are computed from.

    Attributes:
        preset: the preset that was run.
        records: trial records of the evaluation trials.
        validation: trial records of the validation trials (omega selection only).
        omega_star: selected omega per head.
        candidates: per head, the validation grid (``tuning.candidates``).
    """

    preset: Preset
    records: tuple[dict, ...]
    validation: tuple[dict, ...]
    omega_star: Mapping[str, float]
    candidates: Mapping[str, Sequence[Candidate]]

    @functools.cached_property
    def groups(self) -> dict:
        return mt.prepare(self.records).groups

    @functools.cached_property
    def num_invalid(self) -> int:
        return mt.prepare(self.records).num_invalid

    def recs(self, head: str, guidance: str, suite: str, omega: float | None = None) -> list[dict]:
        """Evaluation records of one (head, guidance, suite); omega defaults to the selected one."""
        if guidance in SINGLE_BRANCH_VARIANTS:
            key = (head, guidance, None)
        else:
            w = self.omega_star[head] if omega is None else omega
            key = (head, guidance, round(float(w), 6))
        return list(self.groups.get(key, {}).get(suite, []))

    def grid(self, head: str, guidance: str = "va") -> list[float]:
        """The omegas of a guided variant present in the evaluation records."""
        return sorted(k[2] for k in self.groups if k[0] == head and k[1] == guidance)

    def cf_pooled(self, head: str, guidance: str, suites: Sequence[str], omega=None) -> list[dict]:
        return [r for s in suites for r in self.recs(head, guidance, s, omega)]


def _model(head: str) -> str:
    return paper.model_for_head(head)


def _n(*groups: Sequence) -> str:
    return str(sum(len(g) for g in groups))


def tab1(m: Measured) -> mt.Table:
    """Tab. I: in-domain success with V+L / V only / L only, per head."""
    suites = list(m.preset.in_domain_suites)
    avg = len(suites) >= 2
    cols = ["Head", "Paper model", "Modality", "Guidance", "n"]
    for s in suites:
        cols += [f"{mt.suite_label(s)} ours", f"{mt.suite_label(s)} paper"]
    if avg:
        cols += ["Average ours", "Average paper"]
    rows = []
    for head in m.preset.heads:
        model = _model(head)
        for g in TAB1_GUIDANCE:
            per = [m.recs(head, g, s) for s in suites]
            ref = paper.TAB1[model][g]
            row = [head, paper.MODEL_LABEL[model], paper.TAB1_ROWS[g], g, _n(*per)]
            for s, recs in zip(suites, per, strict=True):
                row += [rate(recs, "faithful_success").format(), pct(ref.get(s))]
            if avg:
                row += [
                    average(per, "faithful_success").format(),
                    pct(paper_average(ref, suites, PAPER_SUITES_TAB1)),
                ]
            rows.append(tuple(row))
    notes = (
        "Success on the in-domain (training-task) suites. V+L = no ablation; V = null "
        "instruction (`vision_only`); L = every object token's features zeroed, the blind "
        "observation (`language_only`).",
        f"Paper: {paper.TAB1_SOURCE}; the paper model with the head's kind of action head.",
    )
    return mt.Table("Tab. I: vision shortcuts on in-domain tasks", tuple(cols), tuple(rows), notes)


def tab2(m: Measured) -> mt.Table:
    """Tab. II: faithful grounding and success on CF-Spatial vs CF-Focused (no guidance)."""
    cols = ["Head", "Paper model", "Metric", "n", "CF-Spatial ours", "CF-Spatial paper",
            "CF-Focused ours", "CF-Focused paper", "paired Δ (Focused - Spatial)"]  # fmt: skip
    rows = []
    for head in m.preset.heads:
        model = _model(head)
        sp = m.recs(head, "none", "libero_cf_spatial")
        fo = m.recs(head, "none", FOCUSED)
        for metric in mt.METRICS:
            field = f"faithful_{metric}"
            ref = paper.TAB2[model][metric]
            test = paired(sp, fo, field, key=_index_seed)
            rows.append((
                head, paper.MODEL_LABEL[model], metric.capitalize(), _n(sp, fo),
                rate(sp, field).format(), pct(ref["libero_cf_spatial"]),
                rate(fo, field).format(), pct(ref[FOCUSED]), test.format(),
            ))  # fmt: skip
    notes = (
        "Faithful grounding / success without guidance. CF-Focused = CF-Spatial with the "
        "training-task object removed; paired on (task index, trial): same instruction, same "
        "initial-state seed.",
        f"Paper: {paper.TAB2_SOURCE}; paper average over its three models: grounding "
        f"{pct(paper.TAB2['Avg.']['grounding']['libero_cf_spatial'])} -> "
        f"{pct(paper.TAB2['Avg.']['grounding'][FOCUSED])}, success "
        f"{pct(paper.TAB2['Avg.']['success']['libero_cf_spatial'])} -> "
        f"{pct(paper.TAB2['Avg.']['success'][FOCUSED])}.",
    )
    return mt.Table("Tab. II: CF-Spatial vs CF-Focused", tuple(cols), tuple(rows), notes)


def _index_seed(r: Mapping[str, Any]) -> tuple:
    return (r["task_index"], r["seed"])


def _side_columns(label: str) -> list[str]:
    return [f"{label} Faithful ours", f"{label} Faithful paper", f"{label} Biased ours",
            f"{label} Biased paper"]  # fmt: skip


def _side_cells(recs_or_per, metric: str, ref, is_avg: bool) -> list[str]:
    out = []
    for i, side in enumerate(("faithful", "biased")):
        field = f"{side}_{metric}"
        p = average(recs_or_per, field) if is_avg else rate(recs_or_per, field)
        out += [p.format(), pct(None if ref is None else ref[i])]
    return out


def tab3(m: Measured) -> mt.Table:
    """Tab. III: none / TF / VA, faithful and biased grounding and success per CF suite."""
    suites = list(m.preset.cf_suites)
    avg = len(suites) >= 2
    cols = ["Head", "Paper model", "Metric", "CAG", "ω", "n"]
    for s in suites:
        cols += _side_columns(mt.suite_label(s))
    if avg:
        cols += _side_columns("Average")
    rows = []
    for head in m.preset.heads:
        model = _model(head)
        for metric in mt.METRICS:
            for g in ("none", "tf", "va"):
                per = [m.recs(head, g, s) for s in suites]
                ref = paper.TAB3[model][metric][g]
                w = mt.omega_label(g, m.omega_star[head])
                row = [head, paper.MODEL_LABEL[model], metric.capitalize(), CAG_LABEL[g], w,
                       _n(*per)]  # fmt: skip
                for s, recs in zip(suites, per, strict=True):
                    row += _side_cells(recs, metric, ref.get(s), False)
                if avg:
                    row += _side_cells(
                        per, metric, paper_average(ref, suites, PAPER_SUITES_TAB3), True
                    )
                rows.append(tuple(row))
    notes = (
        "Faithful = the instructed task, Biased = the scene's training task. TF and VA at the "
        "omega selected per head on the validation trials.",
        f"Paper: {paper.TAB3_SOURCE}. Average: unweighted mean over the suites shown.",
    )
    return mt.Table("Tab. III: LIBERO-CF main table", tuple(cols), tuple(rows), notes)


def tab4(m: Measured) -> mt.Table:
    """Tab. IV: R1-R5 on the ablation suites."""
    suites = list(m.preset.ablation_suites)
    cols = ["Head", "Metric", "Strategy", "Guidance", "ω", "n"]
    for s in suites:
        cols += _side_columns(mt.suite_label(s))
    rows = []
    for head in m.preset.heads:
        for metric in mt.METRICS:
            for g, r_name in paper.TAB4_ROWS.items():
                per = [m.recs(head, g, s) for s in suites]
                row = [head, metric.capitalize(), r_name, g,
                       mt.omega_label(g, m.omega_star[head]), _n(*per)]  # fmt: skip
                ref = paper.TAB4[metric][g]
                for s, recs in zip(suites, per, strict=True):
                    row += _side_cells(recs, metric, ref.get(s), False)
                rows.append(tuple(row))
    notes = (
        "R1 none, R2 language-dropout VLA as both branches, R3 TF, R4 LoRA VA prior, R5 full VA "
        "prior; guided rows at the omega selected per head.",
        f"Paper: {paper.TAB4_SOURCE} (pi0.5 only: compared with both heads).",
    )
    return mt.Table("Tab. IV: CAG training strategies", tuple(cols), tuple(rows), notes)


_FIG4_FIELDS = ("faithful_grounding", "biased_grounding", "faithful_success", "biased_success")
_FIG4_COLS = ("Faithful grounding", "Biased grounding", "Faithful success", "Biased success")


def fig4_table(m: Measured) -> mt.Table:
    """Fig. 4 as numbers: CAG-VA rates averaged over the CF suites at every grid omega."""
    suites = list(m.preset.cf_suites)
    cols = ("Head", "Guidance", "ω", "Selection", "n", *_FIG4_COLS)
    rows = []
    for head in m.preset.heads:
        base = [m.recs(head, "none", s) for s in suites]
        rows.append(
            (head, "none", "-", "", _n(*base), *(average(base, f).format() for f in _FIG4_FIELDS))
        )
        for w in m.grid(head, "va"):
            per = [m.recs(head, "va", s, w) for s in suites]
            sel = "selected" if math.isclose(w, m.omega_star[head]) else ""
            rows.append((head, "va", f"{w:g}", sel, _n(*per), *(average(per, f).format() for f in _FIG4_FIELDS)))  # fmt: skip
    notes = (
        f"Evaluation trials; rates averaged over {', '.join(mt.suite_label(s) for s in suites)}. "
        "'selected' = chosen on the validation trials (next table), not here.",
        f"Paper: {paper.FIG4_SOURCE}; the paper reports curves, not numbers, and uses omega = "
        f"{paper.GUIDANCE_SCALE['pi0.5']:g} for pi0 / pi0.5 and "
        f"{paper.GUIDANCE_SCALE['OpenVLA-OFT']:g} for OpenVLA-OFT.",
    )
    return mt.Table("Fig. 4: guidance scale (evaluation trials)", cols, tuple(rows), notes)


def validation_table(m: Measured) -> mt.Table:
    """The omega selection on the validation trials."""
    cols = ("Head", "Guidance", "ω", "Selection", *_FIG4_COLS, "Paper model", "ω paper")
    rows = []
    for head in m.preset.heads:
        model = _model(head)
        for c in m.candidates.get(head, ()):
            sel = "selected" if math.isclose(c.omega, m.omega_star[head]) else ""
            rows.append((
                head, "va", f"{c.omega:g}", sel, c.faithful_grounding.format(),
                c.biased_grounding.format(), c.faithful_success.format(), c.biased_success.format(),
                paper.MODEL_LABEL[model], f"{paper.GUIDANCE_SCALE[model]:.1f}",
            ))  # fmt: skip
    notes = (
        "Validation trials only (trial numbers from "
        f"{_val_offset()}: rng streams disjoint from the evaluation trials).",
    )
    return mt.Table("Omega selection (validation trials)", cols, tuple(rows), notes)


def _val_offset() -> int:
    from mjx_cf.reproduce.experiments import VAL_TRIAL_OFFSET

    return VAL_TRIAL_OFFSET


def touch_split(recs: Sequence[Mapping[str, Any]]) -> tuple[Proportion, Proportion, Proportion]:
    """(training object first, another object first, nothing touched) as Wilson rates."""
    n = len(recs)
    train = sum(bool(r["biased_grounding"]) for r in recs)
    none = sum(r["first_touched"] < 0 for r in recs)
    return wilson(train, n), wilson(n - train - none, n), wilson(none, n)


def fig2a_panels(m: Measured, head: str, scene: str) -> dict[str, list[dict]]:
    """Panel label -> records: training instruction, each counterfactual one, empty instruction."""
    panels: dict[str, list[dict]] = {}
    train = [r for r in m.recs(head, "none", "libero_spatial") if r["layout"] == scene]
    for r in train:
        panels.setdefault(f"training: {r['instruction']}", []).append(r)
    for r in m.recs(head, "none", "libero_cf_spatial"):
        if r["layout"] == scene:
            panels.setdefault(f"counterfactual: {r['instruction']}", []).append(r)
    empty = [r for r in m.recs(head, "vision_only", "libero_spatial") if r["layout"] == scene]
    if empty:
        panels["empty instruction"] = empty
    return panels


def fig2a_pooled(m: Measured, head: str) -> dict[str, list[dict]]:
    """The three instruction types over every CF-Spatial layout."""
    return {
        "training": m.recs(head, "none", "libero_spatial"),
        "counterfactual": m.recs(head, "none", "libero_cf_spatial"),
        "empty": m.recs(head, "vision_only", "libero_spatial"),
    }


def fig2a_table(m: Measured) -> mt.Table:
    """Fig. 2a as numbers: where the first touch goes under each kind of instruction."""
    cols = ("Head", "Scene", "Instruction type", "Instruction", "n", "Training object first",
            "Another object first", "Nothing touched")  # fmt: skip
    rows = []
    for head in m.preset.heads:
        for kind, recs in fig2a_pooled(m, head).items():
            rows.append((head, "all", kind, "(all tasks)", _n(recs), *(p.format() for p in touch_split(recs))))  # fmt: skip
        for scene in m.preset.scenes:
            for label, recs in fig2a_panels(m, head, scene).items():
                kind, _, text = label.partition(": ")
                rows.append((head, scene, kind, text or "(null tokens)", _n(recs),
                             *(p.format() for p in touch_split(recs))))  # fmt: skip
    notes = (
        "No guidance; training = the layout's LIBERO-Spatial task, counterfactual = CF-Spatial "
        "tasks on the layout, empty = null instruction (`vision_only`) on the same layouts. "
        "'Training object' = the training task's subject (akita_black_bowl_1).",
        f"Paper: {paper.FIG2A_SOURCE} (heatmaps, no numbers).",
    )
    return mt.Table("Fig. 2a: first touch by instruction type", cols, tuple(rows), notes)


def preservation_table(m: Measured) -> mt.Table:
    """In-domain success without and with CAG (at the selected omega), paired tests vs none."""
    suites = list(m.preset.in_domain_suites)
    avg = len(suites) >= 2
    cols = ["Head", "Guidance", "ω", "n"]
    for s in suites:
        cols += [f"{mt.suite_label(s)} success", f"paired Δ {mt.suite_label(s)}"]
    if avg:
        cols += ["Average success", "paired Δ all"]
    rows = []
    for head in m.preset.heads:
        base = [m.recs(head, "none", s) for s in suites]
        for g in ("none", *m.preset.in_domain_guidance):
            per = [m.recs(head, g, s) for s in suites]
            row = [head, g, mt.omega_label(g, m.omega_star[head]), _n(*per)]
            for b, recs in zip(base, per, strict=True):
                row += [
                    rate(recs, "faithful_success").format(),
                    paired(b, recs, "faithful_success").format(),
                ]
            if avg:
                row += [
                    average(per, "faithful_success").format(),
                    paired(
                        [r for b in base for r in b],
                        [r for p in per for r in p],
                        "faithful_success",
                    ).format(),
                ]
            rows.append(tuple(row))
    notes = (
        "In-domain success must not drop under CAG; paired on (suite, task, trial) against "
        "no guidance (the none row is paired with itself: +0.0 pp).",
        f"Paper: {paper.PRESERVATION_SOURCE} (real world; no simulation numbers).",
    )
    return mt.Table("In-domain preservation", tuple(cols), tuple(rows), notes)


def breakdown_records(m: Measured) -> list[dict]:
    """Records of the breakdown scenes: training + CF instructions, none and VA at omega*."""
    out = []
    for head in m.preset.heads:
        for g in ("none", "va"):
            for suite in ("libero_spatial", "libero_cf_spatial"):
                out += [r for r in m.recs(head, g, suite) if r["layout"] in m.preset.scenes]
    return out


def breakdown_tables(m: Measured) -> list[mt.Table]:
    """Tab. VIII format per scene (``metrics.tables.confusion_tables``)."""
    return mt.confusion_tables(breakdown_records(m))


def paired_tables(m: Measured) -> dict[str, mt.Table]:
    """Paired McNemar tables vs no guidance (``metrics.tables.mcnemar_table``) per section."""
    heads = m.preset.heads

    def pick(guidance: Sequence[str], suites: Sequence[str]) -> list[dict]:
        return [r for h in heads for g in guidance for s in suites for r in m.recs(h, g, s)]

    cf = list(m.preset.cf_suites)
    ind = list(m.preset.in_domain_suites)
    abl = list(m.preset.ablation_suites)
    return {
        "tab1": mt.mcnemar_table(
            pick(TAB1_GUIDANCE, ind), metrics=("faithful_success",), suites=ind
        ),
        "tab3": mt.mcnemar_table(pick(("none", "tf", "va"), cf), suites=cf),
        "tab4": mt.mcnemar_table(pick(tuple(paper.TAB4_ROWS), abl), suites=abl),
        "preservation": mt.mcnemar_table(
            pick(("none", *m.preset.in_domain_guidance), ind),
            metrics=("faithful_success",),
            suites=ind,
        ),
    }
