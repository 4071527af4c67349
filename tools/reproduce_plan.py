"""What a reproduce preset will run, without running it: per planned sweep the units, trials,
chunks and simulated control steps, and the number of distinct compiled programs.

    python tools/reproduce_plan.py full     # CPU is fine: builds the plan and loads the bundled policies

Phase 2's sweeps depend on the omega chosen on validation trials; any value gives the same
counts (2.5 is used). Per topology bucket it prints the chunk size (``experiments.chunk_sizes``),
the chunks, the padded share, and a modelled GPU run time (each chunk to its trials' longest
horizon, the early-exit loop's bound when no goal is reached): each chunk's control step costs
STEP_FLOOR_S + STEP_PER_TRIAL_S per compiled trial (the fit to MuJoCo Warp on an H200 with the
policy in the loop, 2026-12-20, benchmarks/README.md: 7.4-9.6 ms at 10-100 trials, 17-21 ms at
1,050-1,700), compiles not included.
"""

import sys

import numpy as np

from mjx_cf.reproduce import experiments
from mjx_cf.reproduce.execute import _program
from mjx_cf.reproduce.presets import get_preset

STEP_FLOOR_S, STEP_PER_TRIAL_S = 8e-3, 8e-6


def main(name: str = "full") -> None:
    p = get_preset(name)
    batches = experiments.canonical_batches(p)
    sizes = experiments.chunk_sizes(p, batches)
    policies = experiments.load_policies(p, None)
    trials = steps = units = 0
    programs = set()
    buckets: dict[int, list] = {}  # position of the canonical batch -> [chunks, trials, modelled s]
    position = {id(b.params): i for i, b in enumerate(batches)}
    phases = (
        ("phase1", experiments.phase1_specs(p)),
        ("phase2", experiments.phase2_specs(p, {h: 2.5 for h in p.heads})),
    )
    for phase, specs in phases:
        for s in specs:
            ps = experiments.plan_spec(s, p, batches, sizes, policies)
            n = sum(len(u.batch.task_index) for u in ps.units)
            k = sum(
                len(u.batch.task_index) * (int(u.batch.max_steps) + p.wait_steps) for u in ps.units
            )
            programs |= {_program(u, cs) for u, cs in zip(ps.units, ps.chunk_sizes, strict=True)}
            for u, cs in zip(ps.units, ps.chunk_sizes, strict=True):
                row = buckets.setdefault(position[id(u.batch.params)], [0, 0, 0.0])
                # the early-exit loop runs a chunk to its trials' longest own horizon at most
                own = np.asarray([t.max_steps for t in u.batch.tasks])[u.batch.task_index]
                own = np.minimum(own, p.max_steps or u.batch.max_steps) + p.wait_steps
                row[0] += u.num_chunks
                row[1] += len(own)
                for c in range(u.num_chunks):
                    horizon = int(own[c * cs : (c + 1) * cs].max())
                    row[2] += horizon * (STEP_FLOOR_S + STEP_PER_TRIAL_S * cs)
            trials, steps, units = trials + n, steps + k, units + len(ps.units)
            print(f"{phase} {s.name}: {len(ps.units)} units, {n} trials, {ps.num_chunks} chunks, "
                  f"{k / 1e6:.2f}M control steps at full horizon")  # fmt: skip
    for b, (chunks, n, secs) in sorted(buckets.items()):
        pad = 1 - n / (chunks * sizes[b])
        print(f"bucket {b} ({batches[b].tasks[0].suite}, ...): chunks of {sizes[b]}, {chunks} chunks, "
              f"{n} trials, {pad:.0%} padding, modelled {secs:.0f} s")  # fmt: skip
    total = sum(r[2] for r in buckets.values())
    print(f"modelled run time {total:.0f} s (without compiles)")
    print(f"preset {name}: {trials} trials, {steps / 1e6:.1f}M control steps at full horizon, {units} units, "
          f"{len(programs)} distinct programs")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])
