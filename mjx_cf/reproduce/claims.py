"""Claims stage: each of the paper's claims, decided from our measured numbers by a stated rule.

Verdicts are ``reproduced``, ``not reproduced``, ``reversed`` or ``not tested``; nothing is
hard-coded, every verdict is a function of the trial records. Three rules, at ``ALPHA = 0.05``:

* ``paired`` (a change between two conditions on the same trials): exact two-sided McNemar
  (``metrics.stats.paired_mcnemar``) on the pairs both conditions share. Reproduced: the change
  has the claimed sign and p < ALPHA; reversed: the opposite sign and p < ALPHA; otherwise not
  reproduced (no significant change either way).
* ``level`` (a rate above a threshold): the Wilson 95% interval. Reproduced: the whole interval
  is above the threshold; reversed: the whole interval is below it; otherwise not reproduced.
* ``no_loss`` (CAG preserves a rate): reversed if the rate drops with p < ALPHA; reproduced if
  it does not, and the Wilson 95% upper bound of the net share of trials lost (baseline-only
  successes minus treatment-only successes, over the pairs) is below NO_LOSS_MARGIN; otherwise
  not reproduced (too few trials to exclude a loss).

``not tested``: a claim that compares two rows which, at the head's validation-selected omega,
are one policy. At omega 1 guidance is ``a_uncond + 1 * (a_cond - a_uncond) = a_cond``: CAG-TF,
CAG-VA (full or LoRA prior) and no guidance all run the VLA's conditional pass, and differ only
by floating-point rounding (which a contact-rich rollout amplifies into a few flipped trials).
Such a claim cannot show an effect, nor pass by one: a "keeps in-domain success" check would pass
by construction. Its numbers stay in the line; R2 (the dropout-trained VLA) is another policy and
stays testable.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from mjx_cf.guidance.cag import PRIOR_VARIANTS, SAME_PARAMS_VARIANTS
from mjx_cf.metrics.stats import McNemar, paired_mcnemar, wilson
from mjx_cf.reproduce import paper
from mjx_cf.reproduce.analysis import FOCUSED, Measured, fig2a_pooled, paired, rate

ALPHA = 0.05
NO_LOSS_MARGIN = 0.10
REPRODUCED, NOT_REPRODUCED, REVERSED = "reproduced", "not reproduced", "reversed"
NOT_TESTED = "not tested"
VERDICTS = (REPRODUCED, NOT_REPRODUCED, REVERSED, NOT_TESTED)
# the rows that are the base VLA's conditional pass at omega 1: no guidance and every two-branch
# variant whose conditional branch is that VLA (R2, "dropout", has its own dropout-trained VLA:
# `experiments.checkpoint_paths`)
SAME_POLICY_AT_OMEGA_1 = frozenset({"none", *SAME_PARAMS_VARIANTS, *PRIOR_VARIANTS}) - {"dropout"}

RULES = {
    "paired": (
        f"exact McNemar on shared trials: claimed sign and p < {ALPHA} -> reproduced; "
        f"opposite sign and p < {ALPHA} -> reversed; else not reproduced"
    ),
    "level": (
        "Wilson 95% interval vs the threshold: all above -> reproduced; all below -> reversed; "
        "else not reproduced"
    ),
    "no_loss": (
        f"drop with McNemar p < {ALPHA} -> reversed; else reproduced if the Wilson 95% upper "
        f"bound of the net share of trials lost is below {100 * NO_LOSS_MARGIN:g}%, else not "
        "reproduced"
    ),
}
NOT_TESTED_RULE = (
    "the validation-selected omega is 1, where every CAG row is the unguided policy "
    "(a = a_cond): the two rows differ only by floating-point rounding"
)


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One claim, decided.

    Attributes:
        claim_id: short id (``III.5``).
        head: the policy head it was measured on.
        source: where the paper makes the claim.
        statement: the claim, in one sentence.
        paper: the paper's numbers behind it.
        ours: our numbers behind the verdict.
        rule: ``'paired'``, ``'level'`` or ``'no_loss'`` (see ``RULES``).
        verdict: one of ``VERDICTS``.
    """

    claim_id: str
    head: str
    source: str
    statement: str
    paper: str
    ours: str
    rule: str
    verdict: str

    def line(self) -> str:
        """The report's one line for this claim."""
        return (
            f"**{self.verdict}** — {self.claim_id} [{self.head}] {self.statement} "
            f"Ours: {self.ours}. Paper: {self.paper}. ({self.source}; rule: {self.rule})"
        )


def untestable(m: Measured, head: str, *guidances: str) -> bool:
    """Whether rows of ``guidances`` at the head's selected omega are all one policy."""
    return math.isclose(m.omega_star[head], 1.0) and set(guidances) <= SAME_POLICY_AT_OMEGA_1


def _unless_one_policy(m: Measured, head: str, v: Verdict, *guidances: str) -> Verdict:
    """``v``, or ``v`` marked ``not tested`` when its rows are one policy (``untestable``)."""
    if not untestable(m, head, *guidances):
        return v
    return dataclasses.replace(
        v, verdict=NOT_TESTED, ours=f"{v.ours}; not tested: {NOT_TESTED_RULE}"
    )


def decide_paired(test: McNemar, direction: int) -> str:
    """Verdict of a paired change; ``direction`` +1 (claimed increase) or -1 (decrease)."""
    if test.n == 0 or math.isnan(test.delta):
        return NOT_REPRODUCED
    if test.p_value < ALPHA and test.delta * direction > 0:
        return REPRODUCED
    if test.p_value < ALPHA and test.delta * direction < 0:
        return REVERSED
    return NOT_REPRODUCED


def decide_level(k: int, n: int, threshold: float) -> str:
    """Verdict of 'the rate k/n is above ``threshold``'."""
    if n == 0:
        return NOT_REPRODUCED
    p = wilson(k, n)
    if p.lo > threshold:
        return REPRODUCED
    if p.hi < threshold:
        return REVERSED
    return NOT_REPRODUCED


def decide_no_loss(test: McNemar) -> str:
    """Verdict of 'the treatment keeps the baseline's rate' (paired: baseline first)."""
    if test.n == 0:
        return NOT_REPRODUCED
    if test.delta < 0 and test.p_value < ALPHA:
        return REVERSED
    net_loss = max(test.b - test.c, 0)  # trials lost net of trials gained
    return REPRODUCED if wilson(net_loss, test.n).hi < NO_LOSS_MARGIN else NOT_REPRODUCED


def _pp(p) -> str:
    return f"{100 * p.p:.1f}% [{100 * p.lo:.1f}, {100 * p.hi:.1f}]"


def _paired_claim(cid, head, source, statement, paper_text, base, treat, field, direction,
                  key=None, names=("none", "guided")) -> Verdict:  # fmt: skip
    test = paired(base, treat, field) if key is None else paired(base, treat, field, key=key)
    ours = (
        f"{field} {names[0]} {_pp(rate(base, field))} -> {names[1]} {_pp(rate(treat, field))}, "
        f"paired {test.format()}"
    )
    return Verdict(cid, head, source, statement, paper_text, ours, "paired",
                   decide_paired(test, direction))  # fmt: skip


def _within_claim(cid, head, source, statement, paper_text, recs, low: str, high: str) -> Verdict:
    """'``high`` exceeds ``low``' on the same trials (e.g. biased vs faithful grounding)."""
    test = paired_mcnemar([bool(r[low]) for r in recs], [bool(r[high]) for r in recs])
    ours = f"{low} {_pp(rate(recs, low))} vs {high} {_pp(rate(recs, high))}, paired {test.format()}"
    return Verdict(
        cid, head, source, statement, paper_text, ours, "paired", decide_paired(test, +1)
    )


def _level_claim(cid, head, source, statement, paper_text, recs, pred, threshold, what) -> Verdict:
    k, n = sum(bool(pred(r)) for r in recs), len(recs)
    ours = f"{what} {_pp(wilson(k, n))} (n={n}) vs threshold {100 * threshold:g}%"
    return Verdict(cid, head, source, statement, paper_text, ours, "level",
                   decide_level(k, n, threshold))  # fmt: skip


def _paper3(model: str, metric: str, g: str, side: int) -> float:
    return paper.TAB3[model][metric][g]["average"][side]


def tab1_claims(m: Measured, head: str) -> list[Verdict]:
    model = paper.model_for_head(head)
    t1 = paper.TAB1[model]
    ind = m.preset.in_domain_suites
    vl = [r for s in ind for r in m.recs(head, "none", s)]
    v = [r for s in ind for r in m.recs(head, "vision_only", s)]
    lo = [r for s in ind for r in m.recs(head, "language_only", s)]
    src = "Tab. I"
    avg = lambda g: f"{t1[g]['average']:.1f}%"  # noqa: E731
    return [
        _paired_claim("I.1", head, src, "Vision alone keeps far more in-domain success than language alone (V only > L only).",
                      f"{paper.MODEL_LABEL[model]} V {avg('vision_only')} vs L {avg('language_only')}",
                      lo, v, "faithful_success", +1, names=("L only", "V only")),
        _paired_claim("I.2", head, src, "Language alone collapses in-domain success (L only < V+L).",
                      f"{paper.MODEL_LABEL[model]} V+L {avg('none')} vs L {avg('language_only')}",
                      vl, lo, "faithful_success", -1, names=("V+L", "L only")),
    ]  # fmt: skip


def tab2_claims(m: Measured, head: str) -> list[Verdict]:
    model = paper.model_for_head(head)
    sp = m.recs(head, "none", "libero_cf_spatial")
    fo = m.recs(head, "none", FOCUSED)
    key = lambda r: (r["task_index"], r["seed"])  # noqa: E731
    out = []
    for i, metric in enumerate(("grounding", "success")):
        ref = paper.TAB2[model][metric]
        out.append(_paired_claim(
            f"II.{i + 1}", head, "Tab. II",
            f"Removing the training-task object raises faithful {metric} (CF-Focused > CF-Spatial).",
            f"{paper.MODEL_LABEL[model]} {ref['libero_cf_spatial']:.1f}% -> {ref[FOCUSED]:.1f}%",
            sp, fo, f"faithful_{metric}", +1, key=key, names=("CF-Spatial", "CF-Focused"),
        ))  # fmt: skip
    return out


_CAG_CLAIMS = (
    # (metric field, direction, wording)
    ("faithful_grounding", +1, "raises faithful grounding"),
    ("biased_grounding", -1, "lowers biased grounding"),
    ("faithful_success", +1, "raises faithful success"),
    ("biased_success", -1, "lowers biased success"),
)


def tab3_claims(m: Measured, head: str) -> list[Verdict]:
    model = paper.model_for_head(head)
    label = paper.MODEL_LABEL[model]
    cf = m.preset.cf_suites
    none = m.cf_pooled(head, "none", cf)
    src = "Tab. III, Sec. V-B"
    out = [
        _within_claim("III.1", head, src, "Counterfactual failure: without guidance the policy grounds the training task's object more often than the instructed one.",
                      f"{label} avg faithful {_paper3(model, 'grounding', 'none', 0):.1f}% vs biased {_paper3(model, 'grounding', 'none', 1):.1f}%",
                      none, "faithful_grounding", "biased_grounding"),
        _within_claim("III.2", head, src, "Counterfactual failure: without guidance the training task succeeds more often than the instructed one.",
                      f"{label} avg faithful {_paper3(model, 'success', 'none', 0):.1f}% vs biased {_paper3(model, 'success', 'none', 1):.1f}%",
                      none, "faithful_success", "biased_success"),
    ]  # fmt: skip
    k = 3
    for g, name in (("tf", "CAG-TF"), ("va", "CAG-VA")):
        treat = m.cf_pooled(head, g, cf)
        for field, direction, wording in _CAG_CLAIMS:
            metric = field.split("_")[1]
            side = 0 if field.startswith("faithful") else 1
            ref = f"{label} avg {_paper3(model, metric, 'none', side):.1f}% -> {_paper3(model, metric, g, side):.1f}%"
            v = _paired_claim(f"III.{k}", head, src, f"{name} {wording} over no guidance.", ref,
                              none, treat, field, direction, names=("none", g))  # fmt: skip
            out.append(_unless_one_policy(m, head, v, "none", g))
            k += 1
    v = _paired_claim(
        f"III.{k}", head, src, "CAG-VA grounds the instruction more often than CAG-TF.",
        f"{label} avg TF {_paper3(model, 'grounding', 'tf', 0):.1f}% vs VA {_paper3(model, 'grounding', 'va', 0):.1f}%",
        m.cf_pooled(head, "tf", cf), m.cf_pooled(head, "va", cf), "faithful_grounding", +1, names=("tf", "va"),
    )  # fmt: skip
    out.append(_unless_one_policy(m, head, v, "tf", "va"))
    return out


def _tab4_ref(metric: str, g: str, side: int) -> str:
    vals = [v[side] for v in paper.TAB4[metric][g].values()]
    return "/".join(f"{v:.1f}%" for v in vals)


def tab4_claims(m: Measured, head: str) -> list[Verdict]:
    abl = m.preset.ablation_suites
    get = lambda g: m.cf_pooled(head, g, abl)  # noqa: E731
    src = "Tab. IV, Sec. V-C"
    r = {g: get(g) for g in paper.TAB4_ROWS}
    ref = lambda metric, a, b, side=0: (  # noqa: E731
        f"pi0.5 (Spatial/Long) {paper.TAB4_ROWS[a]} {_tab4_ref(metric, a, side)} vs "
        f"{paper.TAB4_ROWS[b]} {_tab4_ref(metric, b, side)}"
    )
    specs = [
        ("IV.1", "R3 (TF) raises faithful grounding over R1.", "grounding", "none", "tf", "faithful_grounding", +1, 0),
        ("IV.2", "R3 (TF) raises faithful success over R1.", "success", "none", "tf", "faithful_success", +1, 0),
        ("IV.3", "R4 (LoRA VA) grounds better than R3.", "grounding", "tf", "va_lora", "faithful_grounding", +1, 0),
        ("IV.4", "R5 (full VA) grounds better than R3.", "grounding", "tf", "va", "faithful_grounding", +1, 0),
        ("IV.5", "R5 succeeds more often than R4.", "success", "va_lora", "va", "faithful_success", +1, 0),
        ("IV.6", "R2 (dropout) degrades toward the vision prior: faithful grounding below R1.", "grounding", "none", "dropout", "faithful_grounding", -1, 0),
        ("IV.7", "R2 (dropout) degrades toward the vision prior: biased grounding above R1.", "grounding", "none", "dropout", "biased_grounding", +1, 1),
    ]  # fmt: skip
    return [
        _unless_one_policy(
            m,
            head,
            _paired_claim(
                cid,
                head,
                src,
                text,
                ref(metric, a, b, side),
                r[a],
                r[b],
                field,
                d,
                names=(paper.TAB4_ROWS[a], paper.TAB4_ROWS[b]),
            ),
            a,
            b,
        )
        for cid, text, metric, a, b, field, d, side in specs
    ]


def fig4_claims(m: Measured, head: str) -> list[Verdict]:
    cf = m.preset.cf_suites
    grid = m.grid(head, "va")
    w_max, w_star = max(grid), m.omega_star[head]
    none = m.cf_pooled(head, "none", cf)
    top = m.cf_pooled(head, "va", cf, w_max)
    src = "Fig. 4, Sec. V-C"
    out = [_paired_claim(
        "F4.1", head, src, f"Stronger guidance strengthens language grounding (CAG-VA at the largest omega, {w_max:g}, vs no guidance = omega 1).",
        "curves rise with omega (no numbers printed)", none, top, "faithful_grounding", +1,
        names=("none", f"va ω={w_max:g}"),
    )]  # fmt: skip
    statement = (
        "Over-guidance degrades success: faithful success at the largest grid omega "
        f"({w_max:g}) is below that at the validation-selected omega ({w_star:g})."
    )
    if math.isclose(w_star, w_max):
        out.append(Verdict("F4.2", head, src, statement, "success falls at large omega",
                           f"the validation-selected omega is the grid maximum ({w_max:g}): no over-guidance within the grid",
                           "paired", NOT_REPRODUCED))  # fmt: skip
    else:
        out.append(_paired_claim("F4.2", head, src, statement, "success falls at large omega",
                                 m.cf_pooled(head, "va", cf, w_star), top, "faithful_success", -1,
                                 names=(f"ω={w_star:g}", f"ω={w_max:g}")))  # fmt: skip
    return out


def fig2a_claims(m: Measured, head: str) -> list[Verdict]:
    p = fig2a_pooled(m, head)
    src = "Fig. 2a, Sec. IV-B"
    train = lambda r: r["biased_grounding"]  # noqa: E731
    return [
        _level_claim("F2.1", head, src, "Under the training instruction the first touch goes to the training object (> 50%).",
                     "grasps tightly clustered on the training object", p["training"], train, 0.5,
                     "training object first"),
        _level_claim("F2.2", head, src, "Under counterfactual instructions a substantial share (> 10%) still goes to the training object.",
                     "grasps spread to the training object", p["counterfactual"], train, 0.10,
                     "training object first"),
        _level_claim("F2.3", head, src, "Under counterfactual instructions a substantial share (> 10%) goes to the instructed object.",
                     "grasps spread around the instructed object", p["counterfactual"],
                     lambda r: r["faithful_grounding"], 0.10, "instructed object first"),
        _level_claim("F2.4", head, src, "Under the empty instruction the first touch goes mostly to the training object (> 50%).",
                     "distribution centred on the training object", p["empty"], train, 0.5,
                     "training object first"),
    ]  # fmt: skip


def preservation_claims(m: Measured, head: str) -> list[Verdict]:
    ind = m.preset.in_domain_suites
    base = m.cf_pooled(head, "none", ind)
    out = []
    for i, g in enumerate(m.preset.in_domain_guidance):
        treat = m.cf_pooled(head, g, ind)
        test = paired(base, treat, "faithful_success")
        ours = (f"in-domain success none {_pp(rate(base, 'faithful_success'))} -> {g} "
                f"{_pp(rate(treat, 'faithful_success'))}, paired {test.format()}")  # fmt: skip
        v = Verdict(f"P.{i + 1}", head, "Sec. VI-C summary", f"CAG-{g.upper()} keeps in-domain success.",
                    "real world: no loss on the training tasks", ours, "no_loss", decide_no_loss(test))  # fmt: skip
        out.append(_unless_one_policy(m, head, v, "none", g))
    return out


def breakdown_claims(m: Measured, head: str) -> list[Verdict]:
    scenes = set(m.preset.scenes)
    pick = lambda g: [r for r in m.recs(head, g, "libero_cf_spatial") if r["layout"] in scenes]  # noqa: E731
    base, treat = pick("none"), pick("va")
    wrong = lambda r: {**r, "wrong_object": r["first_touched"] >= 0 and not r["faithful_grounding"]}  # noqa: E731
    v = _paired_claim(
        "VIII.1", head, "Tab. VIII, Sec. VI-C",
        "CAG moves attempts off non-instructed objects (counterfactual failures) in the breakdown scenes.",
        "real world: counterfactual attempts vanish with CAG", [wrong(r) for r in base],
        [wrong(r) for r in treat], "wrong_object", -1, names=("none", "va"),
    )  # fmt: skip
    return [_unless_one_policy(m, head, v, "none", "va")]


CLAIM_GROUPS: Mapping[str, Callable[[Measured, str], list[Verdict]]] = {
    "Tab. I": tab1_claims,
    "Tab. II": tab2_claims,
    "Tab. III": tab3_claims,
    "Tab. IV": tab4_claims,
    "Fig. 4": fig4_claims,
    "Fig. 2a": fig2a_claims,
    "In-domain preservation": preservation_claims,
    "Tab. VIII": breakdown_claims,
}


def evaluate_claims(m: Measured) -> list[Verdict]:
    """Every claim for every head of the preset, in report order."""
    return [v for fn in CLAIM_GROUPS.values() for head in m.preset.heads for v in fn(m, head)]


def tally(verdicts: Sequence[Verdict]) -> dict[str, int]:
    """Count per verdict."""
    return {v: sum(x.verdict == v for x in verdicts) for v in VERDICTS}


def tally_text(t: Mapping[str, int]) -> str:
    """'37 reproduced, 8 not reproduced, 3 reversed, 14 not tested' (zero counts of the last left out)."""
    parts = [f"{t[v]} {v}" for v in VERDICTS if v != NOT_TESTED or t.get(v)]
    return ", ".join(parts)


def as_json(verdicts: Sequence[Verdict]) -> list[dict[str, Any]]:
    return [dataclasses.asdict(v) for v in verdicts]
