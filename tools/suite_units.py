"""Per-unit latency of a `benchmarks.suite_throughput` JSON: ms per control step in the first and
the repeated runs, and the share of run time vs control steps held by the small units.

    python tools/suite_units.py benchmarks/results/suite_throughput_warp_h200_2026-12-20_50_trials.json [--small 500]
"""

import argparse
import json


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("json", nargs="+")
    ap.add_argument("--small", type=int, default=500, help="a unit with fewer trials is small")
    args = ap.parse_args(argv)
    for path in args.json:
        doc = json.load(open(path))
        units = doc["units"]
        print(f"# {path}: {doc['config']['trials']} trials/task, {doc['device']}")
        print(
            f"{'trials':>7} {'steps':>6} {'first s':>8} {'again s':>8} {'ms/step first':>14} {'ms/step again':>14}"
        )
        for u in units:
            steps = u["max_steps"] + doc["config"]["wait_steps"]  # the scan's control steps
            again = u["repeat_run_s"][0] if u["repeat_run_s"] else float("nan")
            print(f"{u['trials']:7d} {steps:6d} {u['run_s']:8.1f} {again:8.1f} "
                  f"{1e3 * u['run_s'] / steps:14.1f} {1e3 * again / steps:14.1f}")  # fmt: skip
        small = [u for u in units if u["trials"] < args.small]
        for key, label in (("run_s", "first runs"), ("repeat", "second runs")):

            def t(u, key=key):
                return u["run_s"] if key == "run_s" else (u["repeat_run_s"] or [float("nan")])[0]

            share_t = sum(map(t, small)) / sum(map(t, units))
            print(f"units under {args.small} trials ({len(small)}, {sum(u['trials'] for u in small)} trials): "
                  f"{100 * share_t:.0f}% of the {label}' time")  # fmt: skip
        share_s = sum(u["control_steps"] for u in small) / sum(u["control_steps"] for u in units)
        print(f"  and {100 * share_s:.0f}% of the control steps\n")


if __name__ == "__main__":
    main()
