"""CAG-VA on CF-Spatial at omega 2.5 guided throughout, only until the first contact (then
omega = 1, the conditional policy alone), and only after it, against no guidance: L1 head,
validation seed 101, 10 trials per task (the flow head at omega 3, under flow/), paired on (task, trial seed) with exact McNemar tests.
Then the flow head's two ways of mixing the branches, at omega 1.5 and 3: the final action chunks
(`--flow-mode final`, the original code's and the sweep's default: flow/const, flow/final_w1.5)
or the velocities at every Euler step (`--flow-mode velocity`: flow/velocity_w1.5,
flow/velocity_w3).
(after_contact/ is the run of `--schedule after_first_contact --schedule-reverse` made before
the sweep passed --schedule-reverse on: what ran is the schedule not reversed, guidance from the
first contact on; its results.json still says schedule_reverse true.)

    python docs/results/cag_until_contact_cpu_2026-12-23/paired.py > paired.txt
"""

import csv
from pathlib import Path

from mjx_cf.metrics.stats import paired_mcnemar, wilson

HERE = Path(__file__).parent
FIELDS = ("faithful_grounding", "biased_grounding", "faithful_success", "biased_success")


def arm(run: Path, guidance: str) -> dict:
    with open(HERE / run / "trials.csv") as f:
        return {(r["task"], r["seed"]): r for r in csv.DictReader(f) if r["guidance"] == guidance}


def report(head: str, root: Path, omega: str, after_contact: bool) -> None:
    arms = {
        "none": arm(root / "const", "none"),
        f"va omega {omega}, throughout": arm(root / "const", "va"),
        f"va omega {omega}, until the first contact": arm(root / "until_contact", "va"),
    }
    if after_contact:
        arms[f"va omega {omega}, from the first contact on"] = arm(root / "after_contact", "va")
    base = arms["none"]
    print(f"=== {head} head")
    for name, trials in arms.items():
        print(f"{name} ({len(trials)} trials)")
        for f in FIELDS:
            ks = [t[f] == "true" for t in trials.values()]
            p = wilson(sum(ks), len(ks))
            line = f"  {f:20} {100 * p.p:5.1f}% [{100 * p.lo:4.1f}, {100 * p.hi:4.1f}]"
            if name != "none":
                keys = sorted(trials)
                t = paired_mcnemar(
                    [base[k][f] == "true" for k in keys], [trials[k][f] == "true" for k in keys]
                )
                line += f"  vs none: {t}"
            print(line)
        grounded = [t for t in trials.values() if t["faithful_grounding"] == "true"]
        done = sum(t["faithful_success"] == "true" for t in grounded)
        print(f"  faithful success of the grounded trials: {done} / {len(grounded)}")
    keys = sorted(base)
    a = arms[f"va omega {omega}, throughout"]
    b = arms[f"va omega {omega}, until the first contact"]
    print("until the first contact vs throughout (paired):")
    for f in FIELDS:
        t = paired_mcnemar([a[k][f] == "true" for k in keys], [b[k][f] == "true" for k in keys])
        print(f"  {f:20} {t}")


report("l1", Path("."), "2.5", after_contact=True)
report("flow", Path("flow"), "3", after_contact=False)


def rates(trials: dict, base: dict) -> str:
    keys = sorted(base)
    cells = []
    for f in FIELDS:
        t = paired_mcnemar(
            [base[k][f] == "true" for k in keys], [trials[k][f] == "true" for k in keys]
        )
        k = sum(trials[key][f] == "true" for key in keys)
        cells.append(f"{100 * k / len(keys):5.1f}% ({100 * t.delta:+5.1f} pp, p={t.p_value:.2g})")
    return " | ".join(cells)


def mixing(title: str, base: dict, arms: dict, omegas: tuple[str, ...]) -> None:
    """The flow head's final-chunk vs per-step velocity mixing against no guidance, per omega."""
    print(f"=== {title}: final-chunk vs velocity mixing (vs none, paired)")
    print(f"{'arm':22} " + " | ".join(f"{f:29}" for f in FIELDS))
    print(f"{'none':22} " + " | ".join(
        f"{100 * sum(t[f] == 'true' for t in base.values()) / len(base):5.1f}%{'':23}" for f in FIELDS
    ))  # fmt: skip
    for name, trials in arms.items():
        print(f"{name:22} {rates(trials, base)}")
    for w in omegas:
        a, b = arms[f"final, omega {w}"], arms[f"velocity, omega {w}"]
        print(f"velocity vs final at omega {w}: {rates(b, a)}")


flow = Path("flow")
mixing(
    "flow head, CAG-VA, validation seed 101",
    arm(flow / "const", "none"),
    {
        "final, omega 1.5": arm(flow / "final_w1.5", "va"),
        "velocity, omega 1.5": arm(flow / "velocity_w1.5", "va"),
        "final, omega 3": arm(flow / "const", "va"),
        "velocity, omega 3": arm(flow / "velocity_w3", "va"),
    },
    ("1.5", "3"),
)
seed7 = flow / "seed7"  # the held-out check of the setting chosen on seed 101
mixing(
    "flow head, CAG-VA, seed 7 (the evaluation seed; JAX physics on this CPU)",
    arm(seed7 / "velocity_w3", "none"),
    {
        "final, omega 3": arm(seed7 / "final_w3", "va"),
        "velocity, omega 3": arm(seed7 / "velocity_w3", "va"),
    },
    ("3",),
)
