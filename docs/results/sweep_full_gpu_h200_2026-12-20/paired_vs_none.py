"""Paired McNemar tests of the CAG-VA sweep against the no-guidance run (same suites, tasks and
seeds), from the two runs' trials.csv.xz, with the sweep's own table code.

    python docs/results/sweep_full_gpu_h200_2026-12-20/paired_vs_none.py > docs/results/sweep_full_gpu_h200_2026-12-20/paired_vs_none.md
"""

import lzma
import os
import tempfile
from pathlib import Path

from mjx_cf.metrics import io as mio
from mjx_cf.metrics import stats, tables

HERE = Path(__file__).parent
records = []
for run in ("none", "va_omega_0.5-3.0"):
    with tempfile.NamedTemporaryFile("wb", suffix=".csv", delete=False) as f:
        f.write(lzma.open(HERE / run / "trials.csv.xz").read())
    records += mio.read_trials_csv(f.name)
    os.unlink(f.name)
print("# Paired tests: CAG-VA at each omega vs no guidance, same (suite, task, seed)\n")
print(
    "From `none/trials.csv.xz` and `va_omega_0.5-3.0/trials.csv.xz` (both `python -m mjx_cf.sweep"
)
print(
    "--suite all ... --trials 50 --impl warp` on one H200, seed 7, bundled checkpoints), merged and"
)
print("tested by `mjx_cf.metrics.tables.mcnemar_table` (`paired_vs_none.py`).\n")
print(tables.mcnemar_table(records).to_markdown())

# Tab. II: CF-Focused against CF-Spatial, unguided, paired on (task index, seed)
none = [r for r in records if r["guidance"] == "none"]
spatial = {(r["task_index"], r["seed"]): r for r in none if r["suite"] == "libero_cf_spatial"}
focused = {
    (r["task_index"], r["seed"]): r for r in none if r["suite"] == "libero_cf_spatial_focused"
}
pairs = sorted(set(spatial) & set(focused))
print("\n### Tab. II: CF-Focused vs CF-Spatial, no guidance, paired on (task, seed)\n")
print(
    "| metric | pairs | CF-Spatial | CF-Focused | b (Spatial only) | c (Focused only) | exact McNemar p |"
)
print("|---|---|---|---|---|---|---|")
for m in ("faithful_grounding", "faithful_success"):
    b = sum(bool(spatial[k][m]) and not focused[k][m] for k in pairs)
    c = sum(bool(focused[k][m]) and not spatial[k][m] for k in pairs)
    rs = 100 * sum(bool(spatial[k][m]) for k in pairs) / len(pairs)
    rf = 100 * sum(bool(focused[k][m]) for k in pairs) / len(pairs)
    print(
        f"| {m} | {len(pairs)} | {rs:.1f}% | {rf:.1f}% | {b} | {c} | {stats.mcnemar_exact(b, c):.4f} |"
    )
