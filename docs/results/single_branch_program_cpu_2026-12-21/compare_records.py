"""Compares the per-trial records of two reproduce runs (every field of every trial).

python docs/results/single_branch_program_cpu_2026-12-21/compare_records.py /tmp/ab_old /tmp/ab_new
"""

import glob
import json
import sys


def load(run: str) -> dict:
    out = {}
    for f in sorted(glob.glob(f"{run}/sweeps/*/chunks/*.json")):
        recs = json.load(open(f))
        recs = recs.get("records", recs) if isinstance(recs, dict) else recs
        sweep = f.split("/sweeps/")[1].split("/")[0]
        for r in recs:
            key = (sweep, r.get("head"), r.get("guidance"), r.get("suite"), r.get("task_index"),
                   r.get("seed"), r.get("omega"))  # fmt: skip
            out[key] = r
    return out


a, b = load(sys.argv[1]), load(sys.argv[2])
print(f"trials: {len(a)} and {len(b)}; same trial keys: {set(a) == set(b)}")
differ = [k for k in a if k in b and a[k] != b[k]]
print(f"trials with any field different: {len(differ)}")
