"""The flow head's CAG-VA with velocity mixing (`--flow-mode velocity`, every Euler step) against
final-chunk mixing (the original code's, the reproduce run's) and no guidance, on every suite:
the sweep runs of this directory paired trial by trial (suite, task, trial number; evaluation
seed 7) with the full reproduce run's flow rows (docs/results/reproduce_full_2026-12-23), exact
McNemar tests.

    python docs/results/flow_velocity_gpu_2026-12-23/paired.py > paired.txt
"""

import csv
import lzma
from pathlib import Path

from mjx_cf.metrics.stats import paired_mcnemar, wilson
from mjx_cf.scenes.registry import CF_SUITES, IN_DOMAIN_SUITES

HERE = Path(__file__).parent
REPRO = HERE.parent / "reproduce_full_2026-12-23" / "trials.csv.xz"


def read(path: Path) -> list[dict]:
    opener = lzma.open if path.suffix == ".xz" else open
    with opener(path, "rt", newline="") as f:
        return [r for r in csv.DictReader(f) if r["head"] == "flow"]


def arm(rows: list[dict], guidance: str, omega: float, sweep: str | None = None) -> dict:
    return {
        (r["suite"], r["task_index"], r["seed"]): r
        for r in rows
        if r["guidance"] == guidance
        and float(r["omega"]) == omega
        and (sweep is None or r["sweep"] == sweep)
    }


def cell(a: dict, keys: list, field: str, base: dict | None = None) -> str:
    ks = [a[k][field] == "true" for k in keys]
    p = wilson(sum(ks), len(ks))
    out = f"{100 * p.p:5.1f}%"
    if base is not None:
        t = paired_mcnemar([base[k][field] == "true" for k in keys], ks)
        out += f" ({100 * t.delta:+5.1f}, p={t.p_value:.1g})"
    return out


def main() -> None:
    repro = read(REPRO)
    none = arm(repro, "none", 1.0)
    runs = {p.parent.parent.name: read(p) for p in sorted(HERE.glob("*/run/trials.csv"))}
    velocity = runs.get("sweep_va_velocity", [])
    same_card_final = runs.get("sweep_va_final", [])
    omegas = sorted({float(r["omega"]) for r in velocity})
    groups = [("CF suites (Tab. III)", [s for s in CF_SUITES if s != "libero_cf_spatial_focused"])]
    groups += [(s, [s]) for s in CF_SUITES] + [(s, [s]) for s in IN_DOMAIN_SUITES]
    groups.append(("in-domain suites", list(IN_DOMAIN_SUITES)))
    fields = ("faithful_grounding", "faithful_success", "biased_success")
    print(f"flow head, CAG-VA; none: {len(none)} trials of the reproduce run")
    for w in omegas:
        vel = arm(velocity, "va", w)
        final = {**arm(repro, "va", w, "va_grid"), **arm(repro, "va", w, "cag_flow")}
        twin = arm(same_card_final, "va", w)
        print(
            f"\n=== omega {w:g}: velocity {len(vel)} trials, final (reproduce run) "
            f"{len(final)}, final (this session's card) {len(twin)}"
        )
        for name, suites in groups:
            keys = sorted(k for k in vel if k[0] in suites and k in none)
            if not keys:
                continue
            print(f"{name} ({len(keys)} trials)")
            for f in fields:
                if f == "biased_success" and suites[0] in IN_DOMAIN_SUITES:
                    continue  # in-domain: the instructed task is the training task
                line = f"  {f:19} none {cell(none, keys, f)}"
                fk = [k for k in keys if k in final]
                if fk:
                    line += f" | final {cell(final, fk, f, none)}"
                line += f" | velocity {cell(vel, keys, f, none)}"
                if fk:
                    line += f" | velocity vs final {cell(vel, fk, f, final)}"
                tk = [k for k in keys if k in twin]
                if tk and fk:
                    tf = [k for k in tk if k in final]
                    line += f" | final here vs there {cell(twin, tf, f, final)}"
                print(line)


if __name__ == "__main__":
    main()
