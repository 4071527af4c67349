"""The control step with the policy in the loop: no policy, one branch, fused CAG, two-call CAG.

    python -m benchmarks.cag_step --batches 16,64 --heads l1,flow --json cag_step.json     # CPU
    python -m benchmarks.cag_step --batches 256,1024,4096,16384 --json cag_step.json      # GPU

What runs: the library's `Evaluator` (one `lax.scan` over control steps, the policy queried every
`--replan` steps under a `lax.cond`, exactly the rollout of a sweep) on the CF-Spatial bucket,
for `--steps` control steps from a fresh reset, with these policies (bundled checkpoints):

  env       no policy: a constant action chunk (the physics alone)
  vla       the VLA, one branch (guidance `none`)
  cag_va    fused CAG-VA: VLA and VA prior params stacked, one vmapped forward (the sweep's)
  cag_tf    fused CAG-TF as the sweep runs it (`evaluate.sweep.guided_apply_for`)
  cag_tf_2b fused CAG-TF as `guidance.make_guided_apply` runs one parameter set: [instruction,
            null] on the batch axis, one forward of 2B (l1)
  naive_tf  two separate policy calls (instruction, then null) mixed by `cag_mix`
  naive_va  two separate policy calls (VLA, then VA prior) mixed by `cag_mix`

All variants of one batch size are branches of ONE compiled program (a `lax.switch` on an
unbatched index passed with the policy params, so only the chosen branch runs): one compile per
batch size instead of one per (variant, head, batch). The policy-only call time (no physics) is
measured separately per variant, head and batch, as a loop of `--policy-reps` calls inside one
jitted program on a synthetic observation of the right shapes, so the split physics vs policy is
visible. Memory: XLA's memory analysis of each compiled rollout program, and the device
allocator's peak bytes after each batch (GPU only; batches run in increasing order, so the peak
after a batch is that batch's peak).

With `--actions fixed` (default) every policy runs and its output stays live, but the env steps
the same constant action in every variant, so all variants simulate identical physics and their
difference is the policy's cost (in closed loop, `--actions policy`, the physics cost itself moves
with the trajectory: more contacts, more solver iterations). Per control step = (wall of one
`run_chunk` call) / `--steps`; it includes the reset (about one physics substep, amortized over
the steps; equal for every variant). Memory column: the allocator's peak on GPU, XLA's estimate
of the program (arguments + outputs + temporaries) on CPU.
"""

from __future__ import annotations

import argparse
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import _common as B
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.evaluate.runner import Evaluator, make_trials
from mjx_cf.evaluate.sweep import Unit, guided_apply_for, policies_for, single_branch_params
from mjx_cf.guidance.cag import GuidanceConfig, cag_mix, make_guided_apply, null_tokens_like
from mjx_cf.policies import model as model_lib
from mjx_cf.scenes.compile import NUM_FEATURES, NUM_TOKENS
from mjx_cf.scenes.registry import get_suite

ACTION = (0.3, -0.2, -0.4, 0.0, 0.0, 0.1, 0.5)  # env_throughput's constant action
VARIANTS = ("env", "vla", "cag_va", "cag_tf", "cag_tf_2b", "naive_va", "naive_tf")
# variant -> the library's guidance variant behind it
LIBRARY_VARIANT = {
    "vla": "none",
    "cag_tf": "tf",
    "cag_va": "va",
    "cag_tf_2b": "tf",
    "naive_tf": "none",
    "naive_va": "none",
}


def shared_params_tf(vla, head: str, flow_mode: str):
    """CAG-TF as `guidance.make_guided_apply` fuses one parameter set: [instruction, null] on
    the batch axis (l1: one forward of 2B), not the sweep's stacked [VLA, VLA] pair."""
    gd = vla.graphdef
    cfg = GuidanceConfig(
        variant="tf",
        head=head,
        flow_mode=flow_mode if head == "flow" else "final",
        flow_steps=vla.config.flow_steps,
    )
    guided = make_guided_apply(
        functools.partial(model_lib.apply_chunk, gd),
        cfg,
        functools.partial(model_lib.encode, gd),
        functools.partial(model_lib.velocity, gd),
    )

    def apply(params, obs, tokens, rng, omega, progress, touched):
        return guided(params, obs, tokens, rng, omega, progress=progress, touched=touched)

    return apply, vla.params


def make_two_call_apply(single_apply):
    """Naive CAG from the library's single-branch policy: two calls, then `cag_mix` (Eq. 3).

    `params = (params_cond, params_uncond)`; the unconditional call gets the null instruction
    and the same rng (flow heads: the same noise, as the fused call).
    """

    def apply(params, obs, tokens, rng, omega, progress, touched):
        params_cond, params_uncond = params
        a_c = single_apply(params_cond, obs, tokens, rng, omega, progress, touched)
        a_u = single_apply(
            params_uncond, obs, null_tokens_like(tokens), rng, omega, progress, touched
        )
        return jnp.clip(cag_mix(a_u, a_c, omega), -1.0, 1.0)

    return apply


def build_policies(batch, heads, variants, flow_mode):
    """([(name, head, apply, params)] for every requested (variant, head), `env` once; the
    instructions at the policies' token length, i32[num_tasks, max_tokens]).

    Raises:
        ValueError: the heads' policies read instructions of different lengths (one rollout
            program holds every branch, so they share one token array).
    """
    out, lengths = [], {}
    for head in heads:
        vla, _ = policies_for(head, "none", None, None)
        lengths[head] = vla.config.max_tokens
        _, prior = policies_for(head, "va", None, None)
        horizon = vla.config.horizon
        single, p_vla = guided_apply_for(
            Unit(head, "none", batch, vla, None, 0, 1), flow_mode, "constant"
        )
        for name in variants:
            if name == "env":
                continue
            lib = LIBRARY_VARIANT[name]
            if name == "naive_tf":
                apply, params = make_two_call_apply(single), (p_vla, p_vla)
            elif name == "naive_va":
                apply, params = (
                    make_two_call_apply(single),
                    (p_vla, single_branch_params("none", prior.params)),
                )
            elif name == "cag_tf_2b":
                apply, params = shared_params_tf(vla, head, flow_mode)
            else:
                uncond = prior if lib == "va" else None
                apply, params = guided_apply_for(
                    Unit(head, lib, batch, vla, uncond, 0, 1), flow_mode, "constant"
                )
            out.append((name, head, apply, params))
    if "env" in variants:
        const = jnp.asarray(ACTION, jnp.float32)

        def env_only(params, obs, tokens, rng, omega, progress, touched):
            return jnp.broadcast_to(const, (tokens.shape[0], horizon, 7))

        out.insert(0, ("env", "-", env_only, ()))
    if len(set(lengths.values())) > 1:
        raise ValueError(
            f"the heads' policies read instructions of different lengths (max_tokens {lengths}); "
            "benchmark them in separate runs (--heads one at a time)"
        )
    return out, batch.tokens_for(vla.config)


def fixed_actions(apply):
    """The policy still runs and its output stays live, but the env gets the constant chunk.

    `where(isnan(a), a, const)` cannot be folded away by XLA, yet equals `const` for finite
    actions, so every variant steps identical physics (same contacts, same solver iterations)
    and the difference between variants is the policy's cost alone.
    """
    const = jnp.asarray(ACTION, jnp.float32)

    def wrapped(params, obs, tokens, rng, omega, progress, touched):
        a = apply(params, obs, tokens, rng, omega, progress, touched)
        return jnp.where(jnp.isnan(a), a, jnp.broadcast_to(const, a.shape))

    return wrapped


def make_switch_apply(policies, actions: str = "fixed"):
    """One guided apply whose params are (branch index, per-branch params): `lax.switch` picks."""
    fns = [p[2] for p in policies]
    if actions == "fixed":
        fns = [f if p[0] == "env" else fixed_actions(f) for f, p in zip(fns, policies, strict=True)]

    def apply(params, obs, tokens, rng, omega, progress, touched):
        index, per_branch = params
        branches = [
            functools.partial(lambda i, f, ops: f(ops[0][i], *ops[1:]), i, f)
            for i, f in enumerate(fns)
        ]
        return jax.lax.switch(
            index, branches, (per_branch, obs, tokens, rng, omega, progress, touched)
        )

    return apply, tuple(p[3] for p in policies)


def policy_only_program(apply, params, batch: int, tokens, reps: int, omega: float):
    """A jitted loop of `reps` policy calls (each input depends on the last output); AOT-compiled."""
    obs = B.synthetic_obs(batch, NUM_TOKENS, NUM_FEATURES)
    tok = jnp.asarray(np.resize(tokens, (batch, tokens.shape[1])))
    om = jnp.full((batch,), omega, jnp.float32)
    progress = jnp.zeros((batch,), jnp.float32)
    touched = jnp.zeros((batch,), bool)

    def loop(params, obs, tok, om):
        def body(i, carry):
            o, acc = carry
            a = apply(
                params, o, tok, jax.random.fold_in(jax.random.PRNGKey(0), i), om, progress, touched
            )
            o = {**o, "proprio": o["proprio"] + 1e-3 * a[:, 0]}
            return o, acc + a[:, 0, 0].sum()

        return jax.lax.fori_loop(0, reps, body, (obs, jnp.float32(0)))[1]

    args = (params, obs, tok, om)
    t0 = time.perf_counter()
    compiled = jax.jit(loop).lower(*args).compile()
    return compiled, args, time.perf_counter() - t0


def main(argv=None) -> int:
    gpu = jax.default_backend() != "cpu"
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--suite", default="libero_cf_spatial", help="the bucket's suite (its first bucket)"
    )
    ap.add_argument("--batches", default="256,1024,4096,16384" if gpu else "16,64")
    ap.add_argument("--heads", default="l1,flow")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--steps", type=int, default=8, help="control steps per timed call (default 8)")
    ap.add_argument("--replan", type=int, default=4, help="actions executed per chunk (default 4)")
    ap.add_argument("--omega", type=float, default=2.0)
    ap.add_argument(
        "--actions",
        default="fixed",
        choices=("fixed", "policy"),
        help="fixed: policies run but the env steps env_throughput's constant action (identical "
        "physics in every variant: differences are policy cost); policy: closed loop",
    )
    ap.add_argument("--flow-mode", default="final", choices=("final", "velocity"))
    ap.add_argument("--repeats", type=int, default=2, help="timed calls per variant (best of)")
    ap.add_argument(
        "--policy-reps", type=int, default=20, help="policy calls per policy-only timing"
    )
    ap.add_argument(
        "--compile-threads", type=int, default=1, help="compile a batch's programs on N threads"
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    batches = sorted(B.parse_ints(args.batches))
    heads = B.parse_names(args.heads)
    variants = [v for v in B.parse_names(args.variants) if v in VARIANTS]
    rep = B.Report("cag_step", "benchmarks.cag_step", argv, args.json, vars(args))

    tasks = get_suite(args.suite)
    n_tasks = len(tasks)
    batch = make_trials(tasks, math.ceil(max(batches) / n_tasks), [args.omega])[0]
    policies, tokens = build_policies(batch, heads, variants, args.flow_mode)
    switch_apply, branch_params = make_switch_apply(policies, args.actions)
    cfg = RolloutConfig(max_steps=args.steps, wait_steps=0, replan=args.replan)
    ev = Evaluator(batch, cfg, switch_apply, seed=0, tokens=tokens)
    rep["bucket"] = batch.scene.key.name
    rep["branches"] = [f"{p[0]}/{p[1]}" for p in policies]
    print(
        f"# cag_step: {args.suite} bucket {batch.scene.key.name}, device {rep['device']}, "
        f"{args.steps} control steps per call, policy every {args.replan}, omega {args.omega}"
    )
    tokens = np.asarray(tokens)
    rows = []
    # compile every program first (the rollout program per batch, the policy-only programs),
    # on --compile-threads threads: XLA compiles release the GIL, tracing does not
    pol = [p for p in policies if p[0] != "env"]
    jobs = []
    for b in batches:
        jobs.append(lambda b=b: B.precompile_evaluator(ev, (jnp.int32(0), branch_params), b))
        jobs += [
            lambda p=p, b=b: policy_only_program(
                p[2], p[3], b, tokens, args.policy_reps, args.omega
            )
            for p in pol
        ]
    done, _, _ = B.compile_all(jobs, args.compile_threads, rep)
    per_batch = 1 + len(pol)
    for k, b in enumerate(batches):
        sel = np.arange(b)
        (rollout_compile_s, memory) = done[k * per_batch]
        policy_programs = done[k * per_batch + 1 : (k + 1) * per_batch]
        entry = {
            "batch": b,
            "rollout_compile_s": rollout_compile_s,
            "rollout_program_memory": memory,
            "variants": {},
        }
        # policy in the loop: each branch of the one compiled program; the repeats go round
        # the variants (not back to back), so a drift in machine load hits every variant alike
        best = {i: float("inf") for i in range(len(policies))}
        with B.compile_events() as extra:
            for _ in range(max(1, args.repeats)):
                for i in best:
                    params = (jnp.int32(i), branch_params)
                    dt, _ = B.timed(lambda p=params, s=sel, n=b: ev.run_chunk(p, s, n))
                    best[i] = min(best[i], dt)
        entry["recompiled_at_call"] = extra.compiles
        for i, (name, head, _, _) in enumerate(policies):
            dt = best[i]
            entry["variants"][f"{name}/{head}"] = {
                "variant": name,
                "head": head,
                "call_s": dt,
                "step_ms": 1e3 * dt / args.steps,
                "control_steps_per_s": b * args.steps / dt,
            }
        # the policy alone, per call (same round-robin)
        best_pol = [float("inf")] * len(pol)
        for _ in range(args.repeats + 1):
            for j, (compiled, pargs, _) in enumerate(policy_programs):
                dt, _ = B.timed(lambda c=compiled, a=pargs: c(*a))
                best_pol[j] = min(best_pol[j], dt)
        for j, ((name, head, _, _), (_, _, pc_s)) in enumerate(
            zip(pol, policy_programs, strict=True)
        ):
            v = entry["variants"][f"{name}/{head}"]
            v["policy_call_ms"] = 1e3 * best_pol[j] / args.policy_reps
            v["policy_compile_s"] = pc_s
        entry["device_memory"] = B.memory_stats()
        _derive(entry, args.replan)
        rep.append("batches", entry)
        rows.extend(_rows(entry))
        print(f"  batch {b}: timed {len(policies)} variants")
    rep.save(complete=True)
    B.print_table(
        f"cag_step on {rep['device']} ({args.steps} steps/call, policy every {args.replan})",
        [
            "batch",
            "variant",
            "head",
            "ms/step",
            "ctrl steps/s",
            "x vla",
            "policy ms/call",
            "policy x vla",
            "policy share",
            "in-loop - env ms",
            "mem MiB",
        ],
        rows,
    )
    return 0


def _derive(entry: dict, replan: int) -> None:
    """Ratios to the single-branch step of the same head, and the physics vs policy split."""
    vs = entry["variants"]
    env = vs.get("env/-")
    for v in vs.values():
        single = vs.get(f"vla/{v['head']}")
        if single and v["variant"] != "env":
            v["ratio_to_single"] = v["step_ms"] / single["step_ms"]
            if "policy_call_ms" in v and "policy_call_ms" in single:
                v["policy_ratio_to_single"] = v["policy_call_ms"] / single["policy_call_ms"]
        if env and v["variant"] != "env":
            v["in_loop_policy_ms_per_step"] = v["step_ms"] - env["step_ms"]
        if "policy_call_ms" in v:
            v["policy_ms_per_step_standalone"] = v["policy_call_ms"] / replan
            if env:  # the policy's share of a control step: standalone call / replan over the step
                v["policy_share"] = v["policy_ms_per_step_standalone"] / (
                    env["step_ms"] + v["policy_ms_per_step_standalone"]
                )
    mem = entry.get("device_memory") or {}
    entry["peak_bytes"] = mem.get("peak_bytes_in_use")


def _rows(entry: dict) -> list:
    peak = B.mib(entry.get("peak_bytes"))
    if peak is None and entry.get("rollout_program_memory"):
        peak = B.mib(entry["rollout_program_memory"]["total_bytes"])  # XLA estimate (CPU)
    out = []
    for v in entry["variants"].values():
        out.append(
            [
                entry["batch"],
                v["variant"],
                v["head"],
                v["step_ms"],
                v["control_steps_per_s"],
                v.get("ratio_to_single"),
                v.get("policy_call_ms"),
                v.get("policy_ratio_to_single"),
                None if "policy_share" not in v else f"{100 * v['policy_share']:.2f}%",
                v.get("in_loop_policy_ms_per_step"),
                peak,
            ]
        )
    return out


if __name__ == "__main__":
    raise SystemExit(main())
