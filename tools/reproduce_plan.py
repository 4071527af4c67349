"""What a reproduce preset will run, without running it: per planned sweep the units, trials,
chunks and simulated control steps, and the number of distinct compiled programs.

    python tools/reproduce_plan.py full     # CPU is fine: builds the plan and loads the bundled policies

Phase 2's sweeps depend on the omega chosen on validation trials; any value gives the same
counts (2.5 is used).
"""

import sys

from mjx_cf.reproduce import experiments
from mjx_cf.reproduce.execute import _program
from mjx_cf.reproduce.presets import get_preset


def main(name: str = "full") -> None:
    p = get_preset(name)
    batches = experiments.canonical_batches(p)
    sizes = experiments.chunk_sizes(p, batches)
    policies = experiments.load_policies(p, None)
    trials = steps = units = 0
    programs = set()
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
            trials, steps, units = trials + n, steps + k, units + len(ps.units)
            print(f"{phase} {s.name}: {len(ps.units)} units, {n} trials, {ps.num_chunks} chunks, "
                  f"{k / 1e6:.2f}M simulated control steps")  # fmt: skip
    print(f"preset {name}: {trials} trials, {steps / 1e6:.1f}M simulated control steps, {units} units, "
          f"{len(programs)} distinct programs")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])
