"""Whole LIBERO-CF at one omega, policy in the loop (fused CAG-VA): compiles, steps/s, wall time.

    python -m benchmarks.suite_throughput --trials 1 --json suite.json                   # CPU
    python -m benchmarks.suite_throughput --trials 50 --compile-threads 8 --json suite.json   # GPU

The plan is the sweep's (`evaluate.sweep.plan`): every task of the suites, grouped into compiled
units (topology bucket x horizon), each unit's trials run through one `Evaluator` program in
chunks of `--chunk-size` (the last chunk padded, as the sweep does). Reports per unit: the
compile time (ahead of the first call; with `--compile-threads` > 1 the units compile
concurrently and per-unit times overlap, so the phase's wall time is the number to read), the run
time and control steps/s; in total: the number of compiles, compile time, control steps/s after
compile, and the wall time. Control steps count real trials only, each with its own task's
horizon (`wait_steps + max_steps`); "simulated" counts what the scan runs (tasks of one bucket
share a program whose scan runs the bucket's longest horizon; past its own a trial's metrics
freeze), padded trials excluded.
A run with fewer than 50 trials per task also prints the projected wall time of 50.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from benchmarks import _common as B
from mjx_cf.env import warp_backend as W
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.evaluate.runner import PACK_BELOW, Evaluator, records
from mjx_cf.evaluate.sweep import guided_apply_for, plan
from mjx_cf.sweep_args import IMPLS

FULL_TRIALS = 50


def main(argv=None) -> int:
    gpu = jax.default_backend() != "cpu"
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--suites", default="all", help="comma list or 'all' (the five LIBERO-CF suites)"
    )
    ap.add_argument("--trials", type=int, default=FULL_TRIALS if gpu else 1, help="trials per task")
    ap.add_argument("--omega", type=float, default=2.0)
    ap.add_argument("--guidance", default="va", choices=("none", "tf", "va", "dropout", "va_lora"))
    ap.add_argument("--head", default="l1", choices=("l1", "flow"))
    ap.add_argument("--chunk-size", type=int, default=16384)
    ap.add_argument(
        "--max-steps", type=int, default=0, help="override every task's horizon (0: the task's)"
    )
    ap.add_argument("--wait-steps", type=int, default=10)
    ap.add_argument("--replan", type=int, default=4)
    ap.add_argument("--compile-threads", type=int, default=1, help="compile the units on N threads")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--impl", default="jax", choices=IMPLS, help="physics (warp: needs warp-lang)")
    ap.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="run each unit N times; the first run is the row's, the others are kept as "
        "repeat_run_s (what a first call costs beyond a warm one, e.g. Warp's graph captures)",
    )
    ap.add_argument(
        "--pack-buckets",
        action="store_true",
        help=f"pack the buckets of fewer than {PACK_BELOW} trials into union programs "
        "(as mjx_cf.sweep --pack-buckets)",
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    suites = B.parse_suites(args.suites)
    gpu_memory = W.share_gpu_memory() if args.impl == "warp" else None  # before JAX starts
    rep = B.Report("suite_throughput", "benchmarks.suite_throughput", argv, args.json, vars(args))
    rep["suites"] = suites
    if args.impl == "warp":
        rep["warp_graph_mode"] = W.graph_mode_name()
        rep["xla_gpu_memory"] = gpu_memory
    t_start = time.perf_counter()
    units = plan(
        suites, [args.head], [args.guidance], [args.omega], args.trials, args.chunk_size,
        pack_below=PACK_BELOW if args.pack_buckets else 0,
    )  # fmt: skip
    setup_s = time.perf_counter() - t_start

    def rollout_cfg(max_steps: int) -> RolloutConfig:
        return RolloutConfig(
            max_steps=args.max_steps or max_steps, wait_steps=args.wait_steps, replan=args.replan
        )

    prepared = []
    for u in units:
        apply, params = guided_apply_for(u, "final", "constant")
        cfg = rollout_cfg(u.batch.max_steps)
        size = min(args.chunk_size, len(u.batch.task_index))
        ev = Evaluator(
            u.batch, cfg, apply, seed=args.seed, tokens=u.batch.tokens_for(u.cond.config),
            impl=args.impl, chunk_size=size,
        )  # fmt: skip
        prepared.append((u, ev, params, size))
    print(
        f"# suite_throughput: {', '.join(suites)}; {len(units)} compiled units, {args.trials} trials/task, "
        f"CAG-{args.guidance} {args.head} omega {args.omega}, physics {args.impl}, "
        f"device {rep['device']} (setup {setup_s:.1f} s)"
    )
    # compile every unit ahead of its first call
    compiled, compile_wall, log = B.compile_all(
        [lambda p=p: B.precompile_evaluator(p[1], p[2], p[3]) for p in prepared],
        args.compile_threads,
        rep,
    )
    rows, unit_rows = [], []
    total_steps, total_useful, total_run = 0, 0, 0.0
    for (u, ev, params, size), (c_s, memory) in zip(prepared, compiled, strict=True):
        n = len(u.batch.task_index)
        cfg = rollout_cfg(u.batch.max_steps)
        steps_per_trial = cfg.max_steps + args.wait_steps  # what the scan simulates
        # what the evaluation needs: each trial's own horizon (tasks of a bucket may differ)
        own = np.asarray([t.max_steps for t in u.batch.tasks])[u.batch.task_index]
        useful = int(np.sum(np.minimum(own, cfg.max_steps) + args.wait_steps))
        runs, recs = [], []
        with B.compile_events() as extra:
            for r in range(max(1, args.repeats)):
                runs.append(0.0)
                for k in range(u.num_chunks):
                    sel = np.arange(k * args.chunk_size, min((k + 1) * args.chunk_size, n))
                    t = time.perf_counter()
                    metrics = ev.run_chunk(params, sel, size)
                    runs[-1] += time.perf_counter() - t
                    if r == 0:
                        recs += records(u.batch, sel, metrics, {})
        run_s = runs[0]
        steps = n * steps_per_trial
        total_steps += steps
        total_useful += useful
        total_run += run_s
        suites_in = sorted({t.suite for t in u.batch.tasks})
        row = {
            "bucket": u.batch.scene.key.name,
            "max_steps": steps_per_trial - args.wait_steps,
            "task_max_steps": u.batch.max_steps,
            "suites": suites_in,
            "tasks": len(u.batch.tasks),
            "trials": n,
            "chunks": u.num_chunks,
            "chunk_size": size,
            "compile_s": c_s,
            "run_s": run_s,
            "repeat_run_s": runs[1:],
            "horizons": sorted({int(h) for h in own}),
            "control_steps": useful,
            "control_steps_per_s": useful / run_s,
            "simulated_control_steps": steps,
            "simulated_control_steps_per_s": steps / run_s,
            "recompiled_at_call": extra.compiles,
            "memory": memory,
            "faithful_grounding": float(np.mean([r["faithful_grounding"] for r in recs])),
            "faithful_success": float(np.mean([r["faithful_success"] for r in recs])),
        }
        unit_rows.append(row)
        rep["units"] = unit_rows
        rows.append(
            [
                row["bucket"],
                ",".join(str(h) for h in row["horizons"]),
                ",".join(s.replace("libero_cf_", "") for s in suites_in),
                row["tasks"],
                n,
                c_s,
                run_s,
                row["control_steps_per_s"],
                row["simulated_control_steps_per_s"],
                row["faithful_success"],
            ]
        )
        again = f" (again: {', '.join(f'{x:.1f}' for x in runs[1:])} s)" if runs[1:] else ""
        print(f"  {row['bucket']} @ {row['max_steps']}: {n} trials in {run_s:.1f} s{again}")
    wall = time.perf_counter() - t_start
    trials = sum(r["trials"] for r in unit_rows)
    total = {
        "units": len(units),
        "compiles": len(units),
        "backend_compiles_of_programs": log.big(1.0),
        "compile_s_sum": float(sum(r["compile_s"] for r in unit_rows)),
        "compile_wall_s": compile_wall,
        "compile_s_max": float(max(r["compile_s"] for r in unit_rows)),
        "setup_s": setup_s,
        "run_s": total_run,
        "trials": trials,
        "control_steps": total_useful,
        "control_steps_per_s_after_compile": total_useful / total_run,
        "simulated_control_steps": total_steps,
        "simulated_control_steps_per_s_after_compile": total_steps / total_run,
        "trials_per_s_after_compile": trials / total_run,
        "wall_s": wall,
        "device_memory": B.memory_stats(),
    }
    if args.trials != FULL_TRIALS:
        scale = FULL_TRIALS / args.trials
        total["projected_50_trials"] = {
            "run_s": total_run * scale,
            "wall_s": setup_s + compile_wall + total_run * scale,
            "note": "run time scaled linearly in trials (an upper bound where larger batches run faster)",
        }
    rep["total"] = total
    rep.save(complete=True)
    B.print_table(
        f"whole {'+'.join(s.replace('libero_cf_', '') for s in suites)} on {rep['device']}, {args.trials} trials/task",
        [
            "bucket",
            "horizons",
            "suites",
            "tasks",
            "trials",
            "compile s",
            "run s",
            "ctrl steps/s",
            "simulated/s",
            "faithful succ.",
        ],
        rows,
    )
    print(
        f"{len(units)} compiles ({compile_wall:.1f} s wall, max {total['compile_s_max']:.1f} s), "
        f"{trials} trials, {total_useful:,} control steps ({total_steps:,} simulated) in {total_run:.1f} s "
        f"after compile = {total['control_steps_per_s_after_compile']:,.0f} control steps/s "
        f"({total['simulated_control_steps_per_s_after_compile']:,.0f} simulated); wall {wall:.1f} s"
    )
    if "projected_50_trials" in total:
        print(f"projected at 50 trials/task: wall {total['projected_50_trials']['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
