"""A preview of the partial full-preset run (77 of phase 1's 114 chunks, H100, 2026-12-23): the
CAG-VA omega grid on the evaluation trials (50 per task), per head and CF suite, with Wilson
intervals, and paired McNemar tests of each omega against omega = 1 (the conditional policy
alone, a_uncond + 1 * (a_cond - a_uncond) = a_cond: no guidance) on the same (task, seed);
then the unguided suites the single-branch sweep has finished (in-domain success, the CF
suites' faithful / biased rates).
Not the report: REPRODUCTION.md comes when the run finishes (phase 2, TF, Tab. I-IV).

    python docs/results/reproduce_full_h100_2026-12-23/preview.py > preview.txt

It reads full_partial.tar.gz beside it, which has left the tree (the finished run is in
../reproduce_full_2026-12-23/); restore it first:
    git show 7f69f24:docs/results/reproduce_full_h100_2026-12-23/full_partial.tar.gz \
        > docs/results/reproduce_full_h100_2026-12-23/full_partial.tar.gz
"""

import json
import tarfile
from pathlib import Path

from mjx_cf.metrics.stats import paired_mcnemar, wilson

HERE = Path(__file__).parent
FIELDS = ("faithful_grounding", "biased_grounding", "faithful_success", "biased_success")


def records(sweep: str) -> list[dict]:
    path = HERE / "full_partial.tar.gz"
    if not path.exists():
        raise SystemExit(
            f"{path} is not here: restore it from git history (see this file's docstring)"
        )
    with tarfile.open(path) as tar:
        return [
            r
            for m in tar.getmembers()
            if m.name.startswith(f"./sweeps/{sweep}/chunks/")
            for r in json.load(tar.extractfile(m))["records"]
            if r["split"] == "evaluation"
        ]


def rate(trials, field: str) -> str:
    p = wilson(sum(bool(t[field]) for t in trials), len(trials))
    return f"{100 * p.p:5.1f} [{100 * p.lo:4.1f},{100 * p.hi:5.1f}]"


recs = records("va_grid")
cells: dict[tuple, dict] = {}
for r in recs:
    cells.setdefault((r["head"], r["suite"]), {}).setdefault(r["omega"], {})[
        (r["task"], r["seed"])
    ] = r
print(f"{len(recs)} evaluation trials of the VA omega grid (50 per task and omega where complete)")
print(
    "cells: rate % [95% Wilson]; paired vs omega 1 on the same (task, seed): change in pp, exact McNemar p"
)
for (head, suite), by_omega in sorted(cells.items()):
    base = by_omega.get(1.0, {})
    print(f"\n{head} {suite}")
    print("  omega    n  " + "  ".join(f"{f:>34}" for f in FIELDS))
    for omega, trials in sorted(by_omega.items()):
        row = []
        for f in FIELDS:
            cell = rate(list(trials.values()), f)
            keys = [k for k in trials if k in base]
            if omega != 1.0 and keys:
                t = paired_mcnemar(
                    [bool(base[k][f]) for k in keys], [bool(trials[k][f]) for k in keys]
                )
                cell += f" {100 * t.delta:+5.1f} p={t.p_value:.0e}"
            row.append(f"{cell:>34}")
        print(f"  {omega:5.1f} {len(trials):4d}  " + "  ".join(row))

unguided: dict[tuple, list] = {}
for r in records("single_branch"):
    unguided.setdefault((r["head"], r["suite"], r["guidance"]), []).append(r)
print("\nsingle-branch sweep, finished suites (in-domain: faithful = biased = the task's success)")
print("head  suite              guidance   n  " + "  ".join(f"{f:>20}" for f in FIELDS))
for (head, suite, guidance), trials in sorted(unguided.items()):
    cells_ = "  ".join(f"{rate(trials, f):>20}" for f in FIELDS)
    print(f"{head:5} {suite:18} {guidance:8} {len(trials):4d}  {cells_}")
