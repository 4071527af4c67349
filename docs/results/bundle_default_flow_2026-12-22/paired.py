"""Paired exact McNemar tests of the flow head's CAG arms (seed7_cag/) against its unguided
trials (seed7_none/): two sweeps on the same seed, so each trial of one has its partner (same
task, trial seed, initial state) in the other. Run from the repository root:
    python docs/results/bundle_default_flow_2026-12-22/paired.py"""

from pathlib import Path

from mjx_cf.metrics import io, tables

here = Path(__file__).parent
records = [
    r
    for run in ("seed7_none", "seed7_cag")
    for r in io.read_trials_csv(here / run / "trials.csv")
    if r["head"] == "flow" and r["suite"] == "libero_cf_spatial"
]
tables.print_table(tables.mcnemar_table(records), use_rich=False)
