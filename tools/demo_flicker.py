"""How often a demo corpus's expert labels flicker, per task: ``python tools/demo_flicker.py DIR``.

A clean demonstration approaches a grasp once and closes once. Two counts per episode, averaged
over the task's kept episodes, show where the (noisy) expert did not:

  reopen  steps whose label opens the fingers right after one that closed them (a grasp abandoned;
          a clean pick-and-place has one, its release)
  zrev    descend -> rise reversals of the label's dz with the grip point low (z < 0.15 m)

docs/results/expert_gates_goal_ab_cpu_2026-12-22 has these for LIBERO-Goal before and after the
expert's noise-proof gates.
"""

from __future__ import annotations

import argparse

import numpy as np

from mjx_cf.policies.dataset import load_dataset

LOW_Z = 0.15


def flicker(arrays: dict[str, np.ndarray], task_id: int) -> dict[str, float]:
    """Mean steps, reopen and zrev per episode of one task of a corpus's arrays."""
    idx = np.flatnonzero(arrays["task_id"] == task_id)
    grip, dz = arrays["actions"][idx, 0, 6], arrays["actions"][idx, 0, 2]
    z, episode = arrays["proprio"][idx, 2], arrays["episode"][idx]
    rows = []
    for e in np.unique(episode):
        m = episode == e
        g, d = grip[m], dz[m]
        reopen = np.sum((g[:-1] > 0.5) & (g[1:] < 0.0))
        zrev = np.sum((d[:-1] < -0.1) & (d[1:] > 0.1) & (z[m][1:] < LOW_Z))
        rows.append((m.sum(), reopen, zrev))
    steps, reopen, zrev = np.mean(rows, axis=0) if rows else (0.0, 0.0, 0.0)
    return {"episodes": len(rows), "steps": steps, "reopen": reopen, "zrev": zrev}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", help="a corpus directory written by python -m mjx_cf.data")
    args = ap.parse_args(argv)
    ds = load_dataset(args.dataset)
    print(f"{'suite':12s} {'task':58s} {'eps':>4s} {'steps':>6s} {'reopen':>7s} {'zrev':>6s}")
    per_task = []
    for t, task in enumerate(ds.manifest["tasks"]):
        f = flicker(ds.arrays, t)
        per_task.append((f["reopen"], f["zrev"]))
        print(
            f"{task['suite'][:12]:12s} {task['name'][:58]:58s} {f['episodes']:4d} "
            f"{f['steps']:6.1f} {f['reopen']:7.2f} {f['zrev']:6.2f}"
        )
    reopen, zrev = np.mean(per_task, axis=0)
    print(f"mean over {len(per_task)} tasks: reopen {reopen:.2f}, zrev {zrev:.2f} per episode")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
