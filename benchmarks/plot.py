"""Throughput (and memory) vs batch size from benchmark JSON files, as PNG.

    python -m benchmarks.plot benchmarks/results/cag_step_*.json benchmarks/results/env_throughput_*.json \
        --out benchmarks/results/throughput_vs_batch.png

Reads `cag_step` JSON (one line per variant/head: control steps/s vs batch, and memory per batch),
`env_throughput` JSON (the env alone, per physics backend) and `physics_backends` JSON (the
physics alone, each backend). Each file's device is in its legend label.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _series(doc: dict, variants: set[str] | None = None) -> tuple[dict, dict]:
    """({label: [(batch, steps/s)]}, {label: [(batch, MiB)]}) of one benchmark document;
    `variants`: the cag_step variants to keep (None: all)."""
    dev = doc.get("device", "?").split(":")[-1]
    thr, mem = {}, {}
    if doc.get("benchmark") == "cag_step":
        for e in doc.get("batches", []):
            for name, v in e["variants"].items():
                if variants is not None and name.split("/")[0] not in variants:
                    continue
                name = "env (cag_step)" if name == "env/-" else name
                thr.setdefault(f"{name} ({dev})", []).append((e["batch"], v["control_steps_per_s"]))
            peak = e.get("peak_bytes") or (e.get("rollout_program_memory") or {}).get("total_bytes")
            if peak:
                kind = "peak" if e.get("peak_bytes") else "XLA estimate"
                mem.setdefault(f"{kind} ({dev})", []).append((e["batch"], peak / 2**20))
    elif doc.get("benchmark") == "env_throughput":
        impl = doc.get("impl", "jax")  # files before impl existed ran the JAX backend
        thr[f"env, {impl} ({dev})"] = [(r["batch"], r["control_steps_per_s"]) for r in doc["mjx"]]
    elif doc.get("benchmark") == "physics_backends":
        for r in doc.get("rows", []):
            for impl in doc["config"]["impls"]:
                if impl in r:
                    label = f"physics alone, {impl} ({dev})"
                    thr.setdefault(label, []).append((r["batch"], r[impl]["control_steps_per_s"]))
    return thr, mem


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("json", nargs="+")
    ap.add_argument("--out", default="benchmarks/results/throughput_vs_batch.png")
    ap.add_argument(
        "--variants",
        default="env,vla,cag_va",
        help="cag_step variants to draw, comma separated, or 'all' (default env,vla,cag_va: the "
        "others lie on the same line, cag_step's table has them)",
    )
    args = ap.parse_args(argv)
    variants = None if args.variants == "all" else set(args.variants.split(","))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thr, mem = {}, {}
    for p in args.json:
        t, m = _series(json.loads(Path(p).read_text()), variants)
        for into, new in ((thr, t), (mem, m)):  # one line per label across files (batch per file)
            for label, pts in new.items():
                into.setdefault(label, []).extend(pts)
    if not thr:
        raise SystemExit("no cag_step, env_throughput or physics_backends data in the given files")
    fig, axes = plt.subplots(1, 2 if mem else 1, figsize=(13 if mem else 8, 5), squeeze=False)
    ax = axes[0, 0]
    colors = plt.get_cmap("tab20").colors
    for i, (label, pts) in enumerate(sorted(thr.items())):
        pts = sorted(pts)
        style = "--" if "H200" in label else "-"  # the two GPU models apart at a glance
        ax.plot([b for b, _ in pts], [s for _, s in pts], style, marker="o", label=label,
                color=colors[i % len(colors)])  # fmt: skip
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch (concurrent trials)")
    ax.set_ylabel("control steps / s")
    ax.set_title("throughput vs batch")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.15), ncol=2)
    if mem:
        ax = axes[0, 1]
        for label, pts in sorted(mem.items()):
            pts = sorted(pts)
            ax.plot([b for b, _ in pts], [s for _, s in pts], marker="s", label=label)
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("batch (concurrent trials)")
        ax.set_ylabel("MiB")
        ax.set_title("memory vs batch (rollout program)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0, -0.15))
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
