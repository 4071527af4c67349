"""Physics alone, MJX's JAX backend against MuJoCo Warp (`impl="warp"`), on one bucket's scene.

    python -m benchmarks.physics_backends --batches 16 --steps 5          # CPU (warp-lang installed)
    python -m benchmarks.physics_backends --batches 1024,4096,16384 --steps 20 --json out.json   # GPU

Both backends start from the same states (`Env.reset` of the suite's tasks, cycled over the
batch), carry each trial's task geometry and masses as batched model fields (`task_model`'s
fields), and run the same `--steps` control steps (`SUBSTEPS` physics steps each) under the same
pure-JAX control law (`gripper.action_to_ctrl` of a constant LIBERO action), in one jitted scan
each. What this measures is the physics the env steps, not the env: no touch flags, predicates or
policy (the env reads its contacts from the JAX backend's arrays; see benchmarks/README.md).
Warp gets the JAX backend's contact and constraint capacities (`naconmax` = batch x the JAX contact
slots per trial, one pool for the batch; `njmax` = the JAX constraint rows per trial), so neither
drops contacts the other keeps. Reported per batch: control steps/s of each, compile time, and how far the two backends'
qpos are apart at the end (max |dq|: a contact-rich rollout diverges at the float level, so this is
a sanity check that Warp steps the same scene, not a parity test). Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from mujoco import mjx

from benchmarks._common import Report, parse_ints
from mjx_cf.env import warp_backend as W
from mjx_cf.env.env import Env
from mjx_cf.scenes import compile as C
from mjx_cf.scenes import gripper
from mjx_cf.scenes.registry import get_suite

ACTION = (0.3, -0.2, -0.4, 0.0, 0.0, 0.1, 0.5)


def task_fields(task, impl: str) -> dict:
    """One trial's model fields (`compile.task_model`'s) in `impl`'s layout."""
    if impl == "warp":
        return W.task_fields(task)
    return {k: getattr(task, k) for k in W.TASK_FIELDS}


def capacities(scene: C.Scene) -> tuple[int, int]:
    """(contact slots, constraint rows) per trial of the JAX backend's data for this scene."""
    d = mjx.make_data(scene.mjx_model)
    return int(d._impl.contact.dist.shape[0]), int(d._impl.efc_J.shape[0])


def rollout_fn(scene: C.Scene, impl: str, batch: int, steps: int):
    """jit(vmap) of: start from a reset's data (JAX backend), forward, `steps` control steps;
    returns the final qpos."""
    ncon, njmax = capacities(scene)
    base = scene.mjx_model if impl == "jax" else W.put_model(scene.mj_model)

    def make_data():
        if impl == "jax":
            return mjx.make_data(base)
        # made inside the vmap: Warp's contact buffer is then one pool for all trials (naconmax is
        # its size across the batch); a data made outside and closed over would be copied per
        # trial, batch x the pool, and its kernels would still see only naconmax contacts
        return mjx.make_data(scene.mj_model, impl=impl, naconmax=batch * ncon, njmax=njmax)

    a = jnp.asarray(ACTION, jnp.float32)
    gq = jnp.asarray(scene.gripper_qpos)

    def one(task, start):
        m = base.replace(**task_fields(task, impl))
        d = make_data().replace(qpos=start.qpos, ctrl=start.ctrl)
        if impl == "warp":
            d = d.replace(**{k: getattr(start, k) for k in W.STATIC_POSE_FIELDS})
        d = mjx.forward(m, d)

        def control(d, _):
            d = d.replace(ctrl=gripper.action_to_ctrl(d.qpos[gq], a))
            d, _ = jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=C.SUBSTEPS)
            return d, None

        d, _ = jax.lax.scan(control, d, None, length=steps)
        return d.qpos

    return jax.jit(jax.vmap(one))


def bench(scene: C.Scene, env: Env, params, batch: int, steps: int, impls) -> dict:
    idx = jnp.arange(batch) % params.present.shape[0]
    tp = jax.tree.map(lambda x: x[idx], params)
    s = jax.jit(jax.vmap(env.reset))(tp, jax.random.split(jax.random.PRNGKey(0), batch))
    row, final = {"batch": batch}, {}
    for impl in impls:
        f = rollout_fn(scene, impl, batch, steps)
        with W.gc_paused(impl):
            t0 = time.perf_counter()
            jax.block_until_ready(f(tp, s.data))
            compile_s = time.perf_counter() - t0
        with W.gc_paused(impl):
            t0 = time.perf_counter()
            final[impl] = jax.block_until_ready(f(tp, s.data))
            dt = time.perf_counter() - t0
        moved = float(jnp.max(jnp.abs(final[impl] - s.data.qpos)))
        row[impl] = {
            "seconds": dt,
            "compile_s": compile_s,
            "control_steps_per_s": batch * steps / dt,
            "finite": bool(jnp.all(jnp.isfinite(final[impl]))),
            "max_abs_qpos_moved": moved,
        }
    if len(final) == 2:
        qa, qb = final.values()
        row["max_abs_qpos_between"] = float(jnp.max(jnp.abs(qa - qb)))
        row["median_abs_qpos_between"] = float(jnp.median(jnp.max(jnp.abs(qa - qb), axis=1)))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", default="libero_cf_spatial")
    ap.add_argument("--batches", default="16")
    ap.add_argument("--steps", type=int, default=5, help="control steps per timed call")
    ap.add_argument("--impls", default="jax,warp")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    impls = args.impls.split(",")
    bad = sorted(set(impls) - {"jax", "warp"})
    if bad:
        ap.error(f"--impls takes jax and/or warp, got {bad}")
    if "warp" in impls:
        gpu_memory = W.share_gpu_memory()  # before anything starts JAX's backend
        try:
            import warp  # noqa: F401
        except ImportError:
            ap.error(
                "--impls warp needs warp-lang (pip install warp-lang==1.18.0), or pass --impls jax"
            )
    tasks = get_suite(args.suite)
    key = C.merge_keys([C.bucket_key(t) for t in tasks])[0]
    scene = C.build_scene(key)
    params = C.stack_params([C.task_params(scene, t, i) for i, t in enumerate(tasks)])
    env = Env(scene)
    ncon, njmax = capacities(scene)
    config = {
        "suite": args.suite,
        "bucket": key.name,
        "impls": impls,
        "steps": args.steps,
        "substeps": C.SUBSTEPS,
        "contact_slots_per_trial": ncon,
        "constraint_rows_per_trial": njmax,
    }
    if "warp" in impls:
        import warp

        config["warp"] = warp.config.version
        config["warp_graph_mode"] = str(W.graph_mode())
        config["xla_gpu_memory"] = gpu_memory
    report = Report("physics_backends", "benchmarks.physics_backends", argv, args.json, config)
    print(
        f"# physics backends, {args.suite} bucket {key.name}, {report['device']}, {report['date']}"
    )
    print(
        f"{'batch':>7s} "
        + " ".join(f"{i + ' ctrl steps/s':>22s} {'compile s':>9s}" for i in impls)
        + f" {'max |dq| between':>17s}"
    )
    for b in parse_ints(args.batches):
        r = bench(scene, env, params, b, args.steps, impls)
        report.append("rows", r)  # rewritten after each batch: a timeout keeps what it measured
        print(
            f"{b:7d} "
            + " ".join(
                f"{r[i]['control_steps_per_s']:22,.0f} {r[i]['compile_s']:9.1f}" for i in impls
            )
            + f" {r.get('max_abs_qpos_between', float('nan')):17.3g}",
            flush=True,
        )
    report.save(complete=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
