"""The guidance-scale sweep as one vmapped compiled program vs a Python loop over omega.

    python -m benchmarks.omega_sweep --tasks 2 --trials 1 --max-steps 40 --json omega.json   # CPU
    python -m benchmarks.omega_sweep --trials 50 --json omega.json                           # GPU

Three ways to evaluate the same trials (tasks x trials x omega, CAG with the bundled
checkpoints, the library's `Evaluator`, same seeds):

  vmap       one TrialBatch with every omega, one compiled program, one call (what the sweep does)
  loop       a Python loop over omega calling that same evaluator on each omega's trials
             (omega traced: one compile at the per-omega chunk size, `n` calls)
  recompile  a Python loop building one evaluator per omega (omega a constant of each program,
             as when it is a static argument or a closure value): one trace and compile per point

Counts traces (a counter in the traced policy function) and backend compiles (jax.monitoring),
and reports compile time and wall time after compile. The vmapped and looped results are
compared trial for trial (same seeds: they differ only where the two chunk shapes make XLA round
differently, and contact-rich rollouts amplify that; per-field agreement goes in the JSON).
`--recompile-points K` runs the recompile mode for the first K points only and projects all
points from the measured compile and run times (labelled as projected).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from benchmarks import _common as B
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.evaluate.runner import Evaluator, make_trials
from mjx_cf.evaluate.sweep import Unit, guided_apply_for, policies_for
from mjx_cf.scenes.registry import get_suite
from mjx_cf.sweep_args import parse_omega

FIELDS = ("first_touched", "first_touch_step", "faithful_success", "biased_success", "grasp_pos")


def _subset(batch, rows):
    return dataclasses.replace(
        batch, task_index=batch.task_index[rows], trial=batch.trial[rows], omega=batch.omega[rows]
    )


def _agreement(a, b, rows_a) -> dict:
    """Per field, the fraction of trials where the vmapped (`a[rows_a]`) and looped (`b`) runs agree."""
    out = {}
    for f in FIELDS:
        x, y = np.asarray(getattr(a, f))[rows_a], np.asarray(getattr(b, f))
        same = (x == y) | (np.isnan(x) & np.isnan(y)) if x.dtype.kind == "f" else x == y
        out[f] = same.reshape(len(x), -1).all(axis=1).tolist()
    gp = np.abs(np.asarray(a.grasp_pos)[rows_a] - np.asarray(b.grasp_pos))
    out["grasp_pos_max_abs_diff"] = float(np.nanmax(gp)) if np.isfinite(gp).any() else 0.0
    return out


def main(argv=None) -> int:
    gpu = jax.default_backend() != "cpu"
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", default="libero_cf_spatial")
    ap.add_argument("--tasks", type=int, default=0, help="first N tasks of the suite (0: all)")
    ap.add_argument(
        "--trials", type=int, default=50 if gpu else 1, help="trials per task and omega"
    )
    ap.add_argument(
        "--omega", default="0.5:3.0", help="guidance scales (sweep grammar; default 6 points)"
    )
    ap.add_argument("--guidance", default="va", choices=("tf", "va", "dropout", "va_lora"))
    ap.add_argument("--head", default="l1", choices=("l1", "flow"))
    ap.add_argument("--max-steps", type=int, default=0, help="horizon (0: the suite's)")
    ap.add_argument("--wait-steps", type=int, default=10)
    ap.add_argument("--replan", type=int, default=4)
    ap.add_argument("--modes", default="vmap,loop,recompile")
    ap.add_argument(
        "--recompile-points", type=int, default=0, help="points run in recompile mode (0: all)"
    )
    ap.add_argument(
        "--compile-threads", type=int, default=1, help="compile vmap and loop programs on N threads"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    modes = B.parse_names(args.modes)
    omegas = [float(w) for w in parse_omega(args.omega)]
    tasks = get_suite(args.suite)
    tasks = tasks[: args.tasks] if args.tasks else tasks
    batches = make_trials(tasks, args.trials, omegas)
    if len(batches) != 1:
        raise SystemExit(
            f"{args.suite} spans {len(batches)} (bucket, horizon) groups; pick tasks of one"
        )
    batch = batches[0]
    cond, uncond = policies_for(args.head, args.guidance, None, None)
    apply, params = guided_apply_for(
        Unit(args.head, args.guidance, batch, cond, uncond, 0, 1), "final", "constant"
    )
    tokens = batch.tokens_for(cond.config)  # the instructions at the policy's token length
    max_steps = args.max_steps or batch.max_steps
    cfg = RolloutConfig(max_steps=max_steps, wait_steps=args.wait_steps, replan=args.replan)
    n = len(batch.task_index)
    per_point = n // len(omegas)
    steps_per_trial = max_steps + args.wait_steps
    rep = B.Report("omega_sweep", "benchmarks.omega_sweep", argv, args.json, vars(args))
    rep["setup"] = {
        "bucket": batch.scene.key.name,
        "tasks": len(tasks),
        "omegas": omegas,
        "trials": n,
        "trials_per_point": per_point,
        "control_steps_per_trial": steps_per_trial,
    }
    print(
        f"# omega_sweep: {args.suite} ({len(tasks)} tasks) x {args.trials} trials x {len(omegas)} omegas "
        f"= {n} trials of {steps_per_trial} steps, CAG-{args.guidance} {args.head}, device {rep['device']}"
    )
    results, swept = {}, None

    def record(name, entry):
        entry["control_steps_per_s_after_compile"] = (
            entry["trials"] * steps_per_trial / entry["run_s"]
        )
        results[name] = entry
        rep["modes"] = results

    if "vmap" in modes or "loop" in modes:
        counter = B.TraceCounter(apply)
        ev = Evaluator(batch, cfg, counter, seed=args.seed, tokens=tokens)
        jobs, names = [], []
        if "vmap" in modes:
            jobs.append(lambda: B.precompile_evaluator(ev, params, n))
            names.append("vmap")
        if "loop" in modes:
            jobs.append(lambda: B.precompile_evaluator(ev, params, per_point))
            names.append("loop")
        with B.compile_events() as log:
            t0 = time.perf_counter()
            compiled = dict(zip(names, B.run_parallel(jobs, args.compile_threads), strict=True))
            compile_wall = time.perf_counter() - t0
        rep["compile"] = {
            "wall_s": compile_wall,
            "events": log.as_dict(),
            "policy_traces": counter.traces,
        }
        if "vmap" in modes:
            with B.compile_events() as extra:
                t0 = time.perf_counter()
                swept = ev.run_chunk(params, np.arange(n), n)
                run_s = time.perf_counter() - t0
            record(
                "vmap",
                {
                    "programs": 1,
                    "calls": 1,
                    "compile_s": compiled["vmap"][0],
                    "run_s": run_s,
                    "trials": n,
                    "recompiled_at_call": extra.compiles,
                    "memory": compiled["vmap"][1],
                },
            )
        if "loop" in modes:
            run_s, agree = 0.0, []
            with B.compile_events() as extra:
                for w in omegas:
                    rows = np.flatnonzero(batch.omega == np.float32(w))
                    t0 = time.perf_counter()
                    out = ev.run_chunk(params, rows, len(rows))
                    run_s += time.perf_counter() - t0
                    if swept is not None:
                        agree.append(_agreement(swept, out, rows))
            same = None
            if agree:  # fraction of trials whose every compared field is identical
                per_trial = np.concatenate([np.all([g[f] for f in FIELDS], axis=0) for g in agree])
                same = {
                    "identical_trials": float(per_trial.mean()),
                    "per_field": {
                        f: float(np.mean(np.concatenate([g[f] for g in agree]))) for f in FIELDS
                    },
                    "grasp_pos_max_abs_diff": max(g["grasp_pos_max_abs_diff"] for g in agree),
                }
            record(
                "loop",
                {
                    "programs": 1,
                    "calls": len(omegas),
                    "compile_s": compiled["loop"][0],
                    "run_s": run_s,
                    "trials": n,
                    "recompiled_at_call": extra.compiles,
                    "agreement_with_vmap": same,
                },
            )
        rep["policy_traces_shared_evaluator"] = counter.traces
    if "recompile" in modes:
        k = args.recompile_points or len(omegas)
        compile_s, run_s, traces = [], [], 0
        with B.compile_events() as log:
            for w in omegas[:k]:
                rows = np.flatnonzero(batch.omega == np.float32(w))
                counter_w = B.TraceCounter(apply)
                ev_w = Evaluator(
                    _subset(batch, rows), cfg, counter_w, seed=args.seed, tokens=tokens
                )
                c_s, _ = B.precompile_evaluator(ev_w, params, len(rows))
                t0 = time.perf_counter()
                ev_w.run_chunk(params, np.arange(len(rows)), len(rows))
                run_s.append(time.perf_counter() - t0)
                compile_s.append(c_s)
                traces += counter_w.traces
        entry = {
            "programs": k,
            "calls": k,
            "points_measured": k,
            "compile_s": float(np.sum(compile_s)),
            "run_s": float(np.sum(run_s)),
            "trials": per_point * k,
            "policy_traces": traces,
            "compile_events": log.as_dict(),
        }
        if k < len(omegas):
            scale = len(omegas) / k
            entry["projected_all_points"] = {
                "programs": len(omegas),
                "compile_s": entry["compile_s"] * scale,
                "run_s": entry["run_s"] * scale,
            }
        record("recompile", entry)
    rep.save(complete=True)
    rows = []
    for name, e in results.items():
        proj = e.get("projected_all_points")
        rows.append(
            [
                name,
                e["programs"] if not proj else f"{e['programs']} (all: {proj['programs']})",
                e["calls"],
                e["trials"],
                e["compile_s"]
                if not proj
                else f"{e['compile_s']:.1f} (all: {proj['compile_s']:.0f})",
                e["run_s"] if not proj else f"{e['run_s']:.1f} (all: {proj['run_s']:.1f})",
                e["control_steps_per_s_after_compile"],
                None
                if not e.get("agreement_with_vmap")
                else f"{100 * e['agreement_with_vmap']['identical_trials']:.0f}%",
            ]
        )
    B.print_table(
        f"omega sweep, {len(omegas)} points, {n} trials, on {rep['device']}",
        [
            "mode",
            "programs",
            "calls",
            "trials",
            "compile s",
            "run s (after compile)",
            "ctrl steps/s",
            "trials == vmap",
        ],
        rows,
    )
    if "vmap" in results:
        print(
            f"vmapped {len(omegas)}-point sweep: {results['vmap']['run_s']:.1f} s after compile "
            f"(goal < 30 s on one H100 at 50 trials/task; this run: {args.trials} trials/task)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
