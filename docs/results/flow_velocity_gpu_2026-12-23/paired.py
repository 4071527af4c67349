"""The flow head's CAG with velocity mixing (`--flow-mode velocity`: the two branches' velocities
mixed at every Euler step) against final-chunk mixing (`--flow-mode final`, the original code's,
the reproduce run's) and no guidance, on every suite, paired trial by trial on (suite, task,
trial number) of the evaluation seed 7 with exact McNemar tests.

Arms: `none` and `final (repro)` are the full reproduce run's flow rows
(docs/results/reproduce_full_2026-12-23: CAG-VA's omega grid on the four CF suites, CAG-VA and
CAG-TF at omega 1.5 on the in-domain suites, CAG-TF at 1.5 on the CF suites); `final (here)` and
`velocity` are this directory's sweeps on one H100 (sweep_va_final, sweep_va_velocity,
sweep_tf_velocity). `final here vs repro` counts the trials whose flag differs between the same
program on two cards and chunkings: the floating-point floor of the comparisons.

    python docs/results/flow_velocity_gpu_2026-12-23/paired.py > docs/results/flow_velocity_gpu_2026-12-23/paired.txt
"""

import csv
import lzma
from pathlib import Path

from mjx_cf.metrics.stats import paired_mcnemar
from mjx_cf.scenes.registry import CF_SUITES, IN_DOMAIN_SUITES

HERE = Path(__file__).parent
REPRO = HERE.parent / "reproduce_full_2026-12-23" / "trials.csv.xz"
TAB3 = [s for s in CF_SUITES if s != "libero_cf_spatial_focused"]
GROUPS = [("CF suites (Tab. III)", TAB3), *[(s, [s]) for s in CF_SUITES]]
GROUPS += [("in-domain suites", list(IN_DOMAIN_SUITES)), *[(s, [s]) for s in IN_DOMAIN_SUITES]]


def read(path: Path) -> list[dict]:
    with lzma.open(path, "rt", newline="") as f:
        return [r for r in csv.DictReader(f) if r["head"] == "flow"]


def arm(rows: list[dict], guidance: str, omega: float) -> dict:
    return {
        (r["suite"], r["task_index"], r["seed"]): r
        for r in rows
        if r["guidance"] == guidance and float(r["omega"]) == omega
    }


def flags(a: dict, keys: list, field: str) -> list[bool]:
    return [a[k][field] == "true" for k in keys]


def rate(a: dict, keys: list, field: str) -> str:
    return f"{100 * sum(flags(a, keys, field)) / len(keys):5.1f}%"


def vs(a: dict, b: dict, keys: list, field: str) -> str:
    """b against a: the change in pp and the exact McNemar p-value."""
    t = paired_mcnemar(flags(a, keys, field), flags(b, keys, field))
    return f"{100 * t.delta:+5.1f} pp (p={t.p_value:.1g})"


def main() -> None:
    repro = read(REPRO)
    runs = {n: read(HERE / n / "trials.csv.xz") for n in ("sweep_va_velocity", "sweep_va_final",
                                                           "sweep_tf_velocity")}  # fmt: skip
    none = arm(repro, "none", 1.0)
    print(f"flow head; no guidance: {len(none)} trials of the reproduce run\n")
    for guidance, vel_run, here_run in (
        ("va", "sweep_va_velocity", "sweep_va_final"),
        ("tf", "sweep_tf_velocity", None),
    ):
        omegas = sorted({float(r["omega"]) for r in runs[vel_run]})
        for w in omegas:
            vel = arm(runs[vel_run], guidance, w)
            final = arm(repro, guidance, w)
            here = arm(runs[here_run], guidance, w) if here_run else {}
            print(f"=== CAG-{guidance.upper()}, omega {w:g}: velocity {len(vel)} trials, final "
                  f"(repro) {len(final)}, final (here) {len(here)}")  # fmt: skip
            for name, suites in GROUPS:
                keys = sorted(k for k in vel if k[0] in suites and k in none)
                if not keys:
                    continue
                in_domain = suites[0] in IN_DOMAIN_SUITES
                fields = ("faithful_success",) if in_domain else (
                    "faithful_grounding", "faithful_success", "biased_success")  # fmt: skip
                print(f"{name} ({len(keys)} trials)")
                for f in fields:
                    label = "success" if in_domain else f
                    line = f"  {label:19} none {rate(none, keys, f)}"
                    line += f" | velocity {rate(vel, keys, f)} {vs(none, vel, keys, f)}"
                    ref = here if all(k in here for k in keys) else final
                    if all(k in ref for k in keys):
                        which = "here" if ref is here else "repro"
                        line += f" | final ({which}) {rate(ref, keys, f)} {vs(none, ref, keys, f)}"
                        line += f" | velocity vs final {vs(ref, vel, keys, f)}"
                    if here and all(k in here and k in final for k in keys):
                        n = sum(
                            a != b
                            for a, b in zip(
                                flags(here, keys, f), flags(final, keys, f), strict=True
                            )
                        )
                        line += f" | final here vs repro: {n} flips"
                    print(line)
            print()
    print("=== CAG-VA vs CAG-TF, both with velocity mixing (Tab. III's VA > TF)")
    for w in sorted({float(r["omega"]) for r in runs["sweep_tf_velocity"]}):
        va, tf = arm(runs["sweep_va_velocity"], "va", w), arm(runs["sweep_tf_velocity"], "tf", w)
        for name, suites in GROUPS[:1] + GROUPS[6:7]:
            keys = sorted(k for k in va if k[0] in suites and k in tf)
            fields = ("faithful_grounding", "faithful_success", "biased_success")
            cells = [f"{f} TF {rate(tf, keys, f)} VA {rate(va, keys, f)} {vs(tf, va, keys, f)}"
                     for f in (fields[1:2] if suites[0] in IN_DOMAIN_SUITES else fields)]  # fmt: skip
            print(f"omega {w:g}, {name} ({len(keys)} trials): " + "; ".join(cells))
    print("\n=== the same program on two cards: final mixing, this H100 vs the reproduce run")
    for w in (1.5, 3.0):
        here, final = arm(runs["sweep_va_final"], "va", w), arm(repro, "va", w)
        keys = sorted(k for k in here if k in final and k[0] in TAB3)
        cells = [f"{f} {rate(final, keys, f)} -> {rate(here, keys, f)} {vs(final, here, keys, f)}"
                 for f in ("faithful_grounding", "faithful_success", "biased_success")]  # fmt: skip
        print(f"omega {w:g}, CF suites ({len(keys)} trials): " + "; ".join(cells))


if __name__ == "__main__":
    main()
