"""Result tables from trial records: paper Tab. III layout, in-domain success, subgoals of
multi-step tasks, McNemar, Tab. VIII.

Conventions (documented once, used by every table):

* Trials with ``invalid=True`` (the simulator diverged, NaN state) are left out of every rate and
  counted in the table notes.
* A suite is counterfactual when ``cf`` is one of the ``_``-separated parts of its name
  (``libero_cf_spatial``); the other suites (``libero_spatial``, ...) are in-domain.
* "Average" is the unweighted mean of the per-suite rates, as in the paper, over the CF suites
  except the diagnostic ``*_focused`` variant; its interval is
  ``stats.mean_of_proportions`` (Wilson at the effective sample size).
* ``none``, ``language_only`` and ``vision_only`` ignore omega: their trials are merged over
  omega (one per suite, task, seed, head) and shown with omega ``-``.
* Records without a ``head`` field get head ``'-'``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from mjx_cf.guidance.cag import GUIDANCE_VARIANTS, SINGLE_BRANCH_VARIANTS
from mjx_cf.metrics.io import normalize_records
from mjx_cf.metrics.stats import mean_of_proportions, paired_mcnemar, wilson

CF_SUITE_ORDER = (
    "libero_cf_spatial",
    "libero_cf_object",
    "libero_cf_long",
    "libero_cf_ood",
    "libero_cf_spatial_focused",
)
IN_DOMAIN_ORDER = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
HEAD_ORDER = ("l1", "flow")
METRICS = ("grounding", "success")
PAIRED_METRICS = ("faithful_grounding", "biased_grounding", "faithful_success", "biased_success")
FAIL = "Fail"

RowKey = tuple[str, str, float | None]  # (head, guidance, omega); omega None if ignored


@dataclasses.dataclass(frozen=True)
class Table:
    """A rendered table: string cells, flat column names, notes printed under it."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    notes: tuple[str, ...] = ()

    def to_markdown(self, heading: str = "###") -> str:
        """GitHub-flavoured Markdown with the title as a heading and notes in italics."""

        def esc(s: str) -> str:
            return str(s).replace("|", "\\|")

        lines = [f"{heading} {self.title}", ""] if heading else []
        lines.append("| " + " | ".join(esc(c) for c in self.columns) + " |")
        lines.append("|" + "|".join("---" for _ in self.columns) + "|")
        lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in self.rows]
        if not self.rows:
            lines.append("| " + " | ".join(["(no trials)"] + [""] * (len(self.columns) - 1)) + " |")
        lines += [""] + [f"*{n}*" for n in self.notes]
        return "\n".join(lines).rstrip() + "\n"

    def to_text(self) -> str:
        """Fixed-width plain text."""
        cells = [self.columns, *self.rows]
        widths = [max(len(str(r[i])) for r in cells) for i in range(len(self.columns))]

        def fmt(row):
            return "  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)).rstrip()

        rule = "  ".join("-" * w for w in widths)
        body = [fmt(r) for r in self.rows] or ["(no trials)"]
        return "\n".join([self.title, fmt(self.columns), rule, *body, *self.notes]) + "\n"

    def to_csv(self) -> str:
        """CSV text (header row, then the rows; title and notes omitted)."""
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.columns)
        writer.writerows(self.rows)
        return buf.getvalue()


def print_table(table: Table, file=None, use_rich: bool | None = None) -> None:
    """Prints a table to the terminal, with ``rich`` when installed (``use_rich=None``)."""
    file = file if file is not None else sys.stdout
    if use_rich is None or use_rich:
        try:
            from rich.console import Console
            from rich.table import Table as RichTable
        except ImportError:
            if use_rich:
                raise
        else:
            rt = RichTable(title=table.title, caption="\n".join(table.notes) or None)
            for c in table.columns:
                rt.add_column(c)
            for row in table.rows:
                rt.add_row(*row)
            lines = table.to_text().splitlines()[1:3]  # header and rule: the widest rows
            width = max(map(len, lines)) + 3 * len(table.columns) + 4
            width = None if getattr(file, "isatty", lambda: False)() else width
            Console(file=file, width=width).print(rt)  # off a terminal: never truncate cells
            return
    file.write(table.to_text())


def is_cf_suite(suite: str) -> bool:
    """Whether a suite is counterfactual (``cf`` is a ``_``-separated part of its name)."""
    return "cf" in suite.lower().split("_")


def suite_label(suite: str) -> str:
    """Display name: ``libero_cf_ood`` -> ``CF-OOD``, ``libero_10`` -> ``LIBERO-10``."""
    parts = suite.split("_")
    if parts and parts[0].lower() == "libero":
        parts = parts[1:]
    words = [p.upper() if p.lower() in ("cf", "ood") else p.capitalize() for p in parts]
    label = "-".join(words) or suite
    return f"LIBERO-{label}" if label.replace("-", "").isdigit() else label


def order_suites(suites: Iterable[str]) -> list[str]:
    """Known suites in paper order, then the rest alphabetically."""
    known = CF_SUITE_ORDER + IN_DOMAIN_ORDER
    return sorted(set(suites), key=lambda s: (known.index(s) if s in known else len(known), s))


def _guidance_rank(g: str) -> int:
    order = list(GUIDANCE_VARIANTS)
    return order.index(g) if g in order else len(order)


def row_sort_key(key: RowKey):
    """Sort key of a (head, guidance, omega) row: head, then variant order, then omega."""
    head, guidance, omega = key
    head_rank = HEAD_ORDER.index(head) if head in HEAD_ORDER else len(HEAD_ORDER)
    omega = -1.0 if omega is None else omega
    return (head_rank, head, _guidance_rank(guidance), guidance, omega)


def omega_label(guidance: str, omega: float | None) -> str:
    """``'-'`` for variants that ignore omega, else the value (``'1.5'``)."""
    return "-" if guidance in SINGLE_BRANCH_VARIANTS or omega is None else f"{omega:g}"


@dataclasses.dataclass(frozen=True)
class _Prepared:
    groups: dict[RowKey, dict[str, list[dict]]]
    num_invalid: int
    num_duplicates: int


def prepare(records: Iterable[Mapping[str, Any]]) -> _Prepared:
    """Validates records, drops invalid ones, groups by (head, guidance, omega) and suite."""
    recs = normalize_records(records)
    groups: dict[RowKey, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    seen: set = set()
    num_invalid = num_dup = 0
    for r in recs:
        if r["invalid"]:
            num_invalid += 1
            continue
        head, guidance = r.get("head", "-"), r["guidance"]
        omega = None if guidance in SINGLE_BRANCH_VARIANTS else round(r["omega"], 6)
        if guidance in SINGLE_BRANCH_VARIANTS:
            unit = (head, guidance, r["suite"], r["task"], r["seed"])
            if unit in seen:
                num_dup += 1
                continue
            seen.add(unit)
        groups[(head, guidance, omega)][r["suite"]].append(r)
    return _Prepared({k: dict(v) for k, v in groups.items()}, num_invalid, num_dup)


def _sorted_keys(groups) -> list[RowKey]:
    return sorted(groups, key=row_sort_key)


def _rate(recs: Sequence[dict], field: str, confidence: float):
    return wilson(sum(r[field] for r in recs), len(recs), confidence)


def _common_notes(prep: _Prepared) -> list[str]:
    notes = []
    if prep.num_invalid:
        notes.append(f"{prep.num_invalid} invalid trial(s) (diverged simulation) left out.")
    if prep.num_duplicates:
        notes.append(
            f"{prep.num_duplicates} repeated trial(s) of omega-independent variants merged."
        )
    return notes


def _default_average(suites: Sequence[str]) -> list[str]:
    return [s for s in suites if not s.endswith("_focused")]


def cf_table(
    records: Iterable[Mapping[str, Any]],
    *,
    suites: Sequence[str] | None = None,
    average_over: Sequence[str] | None = None,
    confidence: float = 0.95,
    digits: int = 1,
) -> Table:
    """Paper Tab. III: grounding and success, Faithful / Biased per CF suite, plus Average.

    Rows are (head, metric, guidance, omega); each cell is ``'p% [lo, hi]'`` (Wilson).

    Args:
        records: trial records (DESIGN.md), any suites; only CF suites are shown by default.
        suites: suites to show as columns (default: the CF suites present, paper order).
        average_over: suites averaged in the Average columns (default: ``suites`` minus
            ``*_focused``); no Average columns when fewer than two.
        confidence: interval coverage.
        digits: decimals of the percentages.
    """
    prep = prepare(records)
    present = {s for g in prep.groups.values() for s in g}
    suites = order_suites(s for s in present if is_cf_suite(s)) if suites is None else suites
    avg = _default_average(suites) if average_over is None else list(average_over)
    show_avg = len(avg) >= 2
    columns = ["Head", "Metric", "Guidance", "ω", "n"]
    for s in suites:
        columns += [f"{suite_label(s)} Faithful", f"{suite_label(s)} Biased"]
    if show_avg:
        columns += ["Average Faithful", "Average Biased"]
    keys = [k for k in _sorted_keys(prep.groups) if any(s in prep.groups[k] for s in suites)]
    rows = []
    for head in dict.fromkeys(k[0] for k in keys):
        for metric in METRICS:
            for key in (k for k in keys if k[0] == head):
                group = prep.groups[key]
                n = sum(len(group.get(s, [])) for s in suites)
                row = [head, metric.capitalize(), key[1], omega_label(key[1], key[2]), str(n)]
                for s in suites:
                    for side in ("faithful", "biased"):
                        recs = group.get(s, [])
                        cell = _rate(recs, f"{side}_{metric}", confidence)
                        row.append(cell.format(digits) if recs else "-")
                if show_avg:
                    complete = all(group.get(s) for s in avg)
                    for side in ("faithful", "biased"):
                        field = f"{side}_{metric}"
                        ks = [sum(r[field] for r in group.get(s, [])) for s in avg]
                        ns = [len(group.get(s, [])) for s in avg]
                        avg_cell = mean_of_proportions(ks, ns, confidence).format(digits)
                        row.append(avg_cell if complete else "-")
                rows.append(tuple(row))
    notes = [
        f"Cells: rate [{100 * confidence:g}% Wilson interval], in %. Faithful = instructed task, "
        "Biased = original training task."
    ]
    if show_avg:
        notes.append(
            f"Average: unweighted mean over {', '.join(suite_label(s) for s in avg)} (rows "
            "missing one of them show '-'); interval by Wilson at the effective sample size."
        )
    return Table(
        "LIBERO-CF (Tab. III layout)",
        tuple(columns),
        tuple(rows),
        tuple(notes + _common_notes(prep)),
    )


def in_domain_table(
    records: Iterable[Mapping[str, Any]],
    *,
    suites: Sequence[str] | None = None,
    confidence: float = 0.95,
    digits: int = 1,
) -> Table:
    """Success on in-domain (training-task) suites under the same guidance settings.

    Rows (head, guidance, omega); columns per in-domain suite (``faithful_success``, the
    instructed task being the training task) and their unweighted Average.
    """
    prep = prepare(records)
    present = {s for g in prep.groups.values() for s in g}
    suites = order_suites(s for s in present if not is_cf_suite(s)) if suites is None else suites
    columns = ["Head", "Guidance", "ω", "n"] + [f"{suite_label(s)} Success" for s in suites]
    show_avg = len(suites) >= 2
    if show_avg:
        columns.append("Average Success")
    rows = []
    for key in _sorted_keys(prep.groups):
        group = prep.groups[key]
        if not any(s in group for s in suites):
            continue
        n = sum(len(group.get(s, [])) for s in suites)
        row = [key[0], key[1], omega_label(key[1], key[2]), str(n)]
        for s in suites:
            recs = group.get(s, [])
            row.append(_rate(recs, "faithful_success", confidence).format(digits) if recs else "-")
        if show_avg:
            ks = [sum(r["faithful_success"] for r in group.get(s, [])) for s in suites]
            ns = [len(group.get(s, [])) for s in suites]
            complete = all(group.get(s) for s in suites)
            row.append(mean_of_proportions(ks, ns, confidence).format(digits) if complete else "-")
        rows.append(tuple(row))
    notes = [f"Cells: success rate [{100 * confidence:g}% Wilson interval], in %."]
    return Table(
        "In-domain success", tuple(columns), tuple(rows), tuple(notes + _common_notes(prep))
    )


def _multi_step(recs: Sequence[dict]) -> list[dict]:
    return [r for r in recs if r.get("num_subgoals", 0) >= 2]


def subgoal_table(
    records: Iterable[Mapping[str, Any]], *, confidence: float = 0.95, digits: int = 1
) -> Table:
    """Partial progress on multi-step instructed goals (LIBERO-10's "put both ... in the basket").

    Rows (head, guidance, omega); per suite with such tasks: the share of their trials in which at
    least one goal atom held (Wilson interval) and the share of their goals' atoms that held at
    once, pooled over the trials. Records without ``num_subgoals`` (written before it was recorded) are left out.
    """
    prep = prepare(records)
    present = {s for g in prep.groups.values() for s, recs in g.items() if _multi_step(recs)}
    suites = order_suites(present)
    columns = ["Head", "Guidance", "ω", "n"]
    for s in suites:
        columns += [f"{suite_label(s)} ≥1 subgoal", f"{suite_label(s)} subgoals reached"]
    rows = []
    for key in _sorted_keys(prep.groups):
        group = {s: _multi_step(prep.groups[key].get(s, [])) for s in suites}
        if not any(group.values()):
            continue
        row = [key[0], key[1], omega_label(key[1], key[2]), str(sum(map(len, group.values())))]
        for s in suites:
            recs = group[s]
            if not recs:
                row += ["-", "-"]
                continue
            some = wilson(sum(r["faithful_subgoals"] >= 1 for r in recs), len(recs), confidence)
            share = sum(r["faithful_subgoals"] for r in recs) / sum(r["num_subgoals"] for r in recs)
            row += [some.format(digits), f"{100 * share:.{digits}f}"]
        rows.append(tuple(row))
    notes = [
        f"Tasks whose instructed goal has >= 2 atoms only. ≥1 subgoal: trials in which at least one "
        f"atom held [{100 * confidence:g}% Wilson interval]; subgoals reached: the atoms that held at "
        "once, over all atoms of those trials (no interval: atoms of one trial are not "
        "independent), in %."
    ]
    return Table(
        "Subgoals of multi-step tasks",
        tuple(columns),
        tuple(rows),
        tuple(notes + _common_notes(prep)),
    )


def mcnemar_table(
    records: Iterable[Mapping[str, Any]],
    *,
    baseline: str = "none",
    metrics: Sequence[str] = PAIRED_METRICS,
    suites: Sequence[str] | None = None,
) -> Table:
    """Paired exact McNemar tests of every guidance row against ``baseline`` (same head).

    Trials are paired on (suite, task, seed); cells read ``'+12.0 pp (b=3, c=15) p=0.0075'``
    with b = baseline-only successes, c = guided-only successes. The "All CF" column pools the
    pairs of all CF suites shown.

    Args:
        records: trial records.
        baseline: the guidance variant compared against (default ``'none'``, R1).
        metrics: boolean record fields to compare.
        suites: suites to show (default: all present, paper order).
    """
    prep = prepare(records)
    present = {s for g in prep.groups.values() for s in g}
    suites = order_suites(present) if suites is None else list(suites)
    cf = [s for s in suites if is_cf_suite(s)]
    base: dict[tuple, dict] = {}
    for (head, guidance, _), group in prep.groups.items():
        if guidance == baseline:
            for s, recs in group.items():
                for r in recs:
                    base.setdefault((head, s, r["task"], r["seed"]), r)
    columns = ["Head", "Metric", "Guidance", "ω", "pairs"] + [suite_label(s) for s in suites]
    if len(cf) >= 2:
        columns.append("All CF")
    rows, unmatched = [], 0
    for key in _sorted_keys(prep.groups):
        head, guidance, omega = key
        if guidance == baseline:
            continue
        group = prep.groups[key]
        pairs: dict[str, list[tuple[dict, dict]]] = {}
        for s in suites:
            matched = []
            for r in group.get(s, []):
                b = base.get((head, s, r["task"], r["seed"]))
                if b is None:
                    unmatched += 1
                else:
                    matched.append((b, r))
            pairs[s] = matched
        num_pairs = sum(len(p) for p in pairs.values())
        if num_pairs == 0:
            continue
        for metric in metrics:
            row = [head, metric, guidance, omega_label(guidance, omega), str(num_pairs)]

            def test(pp, metric=metric):
                if not pp:
                    return "-"
                return paired_mcnemar(
                    [b[metric] for b, _ in pp], [r[metric] for _, r in pp]
                ).format()

            row += [test(pairs[s]) for s in suites]
            if len(cf) >= 2:
                row.append(test([p for s in cf for p in pairs[s]]))
            rows.append(tuple(row))
    notes = [
        f"Exact two-sided McNemar vs {baseline!r} on the same (suite, task, seed); "
        "b = baseline-only successes, c = guided-only successes, pp = percentage points."
    ]
    if unmatched:
        notes.append(f"{unmatched} guided trial(s) without a {baseline!r} partner left out.")
    return Table(
        f"Paired tests vs {baseline}",
        tuple(columns),
        tuple(rows),
        tuple(notes + _common_notes(prep)),
    )


def _executed(r: dict) -> str:
    return r["first_touched_name"] if r["first_touched"] >= 0 else FAIL


def _cell_success(r: dict) -> bool:
    if "target_name" in r:
        return r["faithful_success"] if _executed(r) == r["target_name"] else r["biased_success"]
    return r["faithful_success"] or r["biased_success"]


def confusion_tables(records: Iterable[Mapping[str, Any]]) -> list[Table]:
    """Paper Tab. VIII: instructed target vs executed object, one table per scene/layout.

    Rows are (head, guidance, omega, instruction); columns are the executed object, i.e. the
    first object touched by the gripper, plus ``Fail`` (no touch). Cells read
    ``'successes/attempts'``; Fail cells hold the count. The scene is the record's ``scene``
    field (else its suite), the instruction its ``target_name`` (else its ``task``).

    A success in the instructed column is ``faithful_success``; in another column it is
    ``biased_success`` (the training task, the only other condition the benchmark checks).
    Without ``target_name`` the instructed column is unknown and a cell counts either success.
    """
    prep = prepare(records)
    by_scene: dict[str, dict[tuple, list[dict]]] = defaultdict(lambda: defaultdict(list))
    has_target = True
    for key, group in prep.groups.items():
        for recs in group.values():
            for r in recs:
                has_target &= "target_name" in r
                instr = r.get("target_name", r["task"])
                by_scene[r.get("scene", r["suite"])][(*key, instr)].append(r)
    tables = []
    for scene in sorted(by_scene):
        rows_by_key = by_scene[scene]
        instructed = list(dict.fromkeys(k[3] for k in sorted(rows_by_key, key=lambda k: k[3])))
        executed = {_executed(r) for recs in rows_by_key.values() for r in recs} - {FAIL}
        objects = [o for o in instructed if o in executed] + sorted(executed - set(instructed))
        columns = ["Head", "Guidance", "ω", "Instruction", *objects, FAIL]
        rows = []
        for key in sorted(rows_by_key, key=lambda k: (*row_sort_key(k[:3]), k[3])):
            recs = rows_by_key[key]
            row = [key[0], key[1], omega_label(key[1], key[2]), key[3]]
            for obj in objects:
                hit = [r for r in recs if _executed(r) == obj]
                row.append(f"{sum(_cell_success(r) for r in hit)}/{len(hit)}" if hit else "")
            fails = sum(_executed(r) == FAIL for r in recs)
            row.append(str(fails) if fails else "")
            rows.append(tuple(row))
        notes = [
            "Rows: instructed target; columns: first object touched. Cells: successes/attempts; "
            "Fail: trials without any touch."
        ]
        if not has_target:
            notes.append("Records lack target_name: rows are tasks; a cell counts either success.")
        tables.append(
            Table(f"Instructed vs executed: {scene}", tuple(columns), tuple(rows), tuple(notes))
        )
    return tables


def summarize(records: Iterable[Mapping[str, Any]], confidence: float = 0.95) -> list[dict]:
    """Machine-readable rates per (head, guidance, omega, suite) for ``results.json``.

    Returns:
        One dict per group: head, guidance, omega (None if ignored), suite, n, and for each
        metric in ``PAIRED_METRICS`` a dict ``{k, rate, lo, hi}``.
    """
    prep = prepare(records)
    out = []
    for key in _sorted_keys(prep.groups):
        head, guidance, omega = key
        for suite in order_suites(prep.groups[key]):
            recs = prep.groups[key][suite]
            entry: dict[str, Any] = {
                "head": head,
                "guidance": guidance,
                "omega": omega,
                "suite": suite,
                "n": len(recs),
            }
            for m in PAIRED_METRICS:
                p = _rate(recs, m, confidence)
                entry[m] = {"k": p.k, "rate": p.p, "lo": p.lo, "hi": p.hi}
            multi = _multi_step(recs)
            if multi:
                entry["faithful_subgoals"] = {
                    "trials": len(multi),
                    "reached": sum(r["faithful_subgoals"] for r in multi),
                    "atoms": sum(r["num_subgoals"] for r in multi),
                }
            out.append(entry)
    return out
