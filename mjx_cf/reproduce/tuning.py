"""Selection stage: the guidance scale per head, chosen on the validation trials only.

Rule (the paper picks omega "to achieve the best manipulation performance"): per head, the omega
of the grid with the highest faithful success of CAG-VA averaged (unweighted) over the CF suites;
ties go to the higher averaged faithful grounding, then to the smaller omega (less guidance).
The evaluation trials never enter the choice.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from mjx_cf.metrics.stats import Proportion, mean_of_proportions
from mjx_cf.metrics.tables import prepare

RULE = (
    "per head, the grid omega with the highest CAG-VA faithful success averaged over the CF "
    "suites on the validation trials; ties: higher faithful grounding, then smaller omega"
)
TUNED_VARIANT = "va"


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One grid point on the validation trials (rates averaged over the CF suites)."""

    head: str
    omega: float
    faithful_success: Proportion
    faithful_grounding: Proportion
    biased_grounding: Proportion
    biased_success: Proportion


def average(groups: Mapping[str, Sequence[dict]], suites: Sequence[str], field: str) -> Proportion:
    """Unweighted mean over ``suites`` of the rate of boolean ``field`` (Wilson at n_eff)."""
    ks = [sum(bool(r[field]) for r in groups.get(s, ())) for s in suites]
    ns = [len(groups.get(s, ())) for s in suites]
    return mean_of_proportions(ks, ns)


def candidates(
    validation: Iterable[Mapping[str, Any]], heads: Sequence[str], suites: Sequence[str]
) -> dict[str, list[Candidate]]:
    """Per head, every grid omega of the tuned variant with its averaged validation rates."""
    groups = prepare(validation).groups
    out: dict[str, list[Candidate]] = {h: [] for h in heads}
    for (head, guidance, omega), by_suite in sorted(
        groups.items(), key=lambda kv: (kv[0][0], kv[0][2] or 0.0)
    ):
        if guidance != TUNED_VARIANT or head not in out:
            continue
        rates = {
            f: average(by_suite, suites, f)
            for f in (
                "faithful_success",
                "faithful_grounding",
                "biased_grounding",
                "biased_success",
            )
        }
        out[head].append(Candidate(head, float(omega), **rates))
    return out


def select_omega(
    validation: Iterable[Mapping[str, Any]], heads: Sequence[str], suites: Sequence[str]
) -> tuple[dict[str, float], dict[str, list[Candidate]]]:
    """(omega per head, the candidates it was chosen from), by ``RULE``.

    Raises:
        ValueError: a head without validation trials of the tuned variant.
    """
    cands = candidates(validation, heads, suites)
    best = {}
    for head in heads:
        if not cands[head]:
            raise ValueError(f"no validation trials of {TUNED_VARIANT!r} for head {head!r}")
        top = max(
            cands[head],
            key=lambda c: (c.faithful_success.p, c.faithful_grounding.p, -c.omega),
        )
        best[head] = top.omega
    return best, cands
