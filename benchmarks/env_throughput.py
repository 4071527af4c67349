"""Control steps/s of the batched MJX env vs C MuJoCo on the same model, in one run.

    python -m benchmarks.env_throughput                      # CPU, small batches
    python -m benchmarks.env_throughput --batches 256,1024,4096 --steps 50 --json out.json   # GPU

MJX: `jit(vmap(env.step))` over a scan of `--steps` control steps (20 Hz, 10 physics substeps
each) with a constant action, after a warm-up call (compile time reported separately).
C MuJoCo: single-thread `mj_step` loop, and `mujoco.rollout` with all CPU threads, on the same
MjModel carrying one task's geometry, over the same number of physics steps per trial.
Prints a table and writes JSON with machine, versions and the exact command.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_cf.env import warp_backend as W
from mjx_cf.env.env import Env
from mjx_cf.grounding.parity import host_model
from mjx_cf.metrics.io import command_line, host_cpu
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

ACTION = (0.3, -0.2, -0.4, 0.0, 0.0, 0.1, 0.5)


def bench_mjx(env: Env, params, batch: int, steps: int) -> dict:
    n_tasks = params.present.shape[0]
    idx = jnp.arange(batch) % n_tasks
    tp = jax.tree.map(lambda x: x[idx], params)
    rngs = jax.random.split(jax.random.PRNGKey(0), batch)
    a = jnp.asarray(ACTION, jnp.float32)

    @jax.jit
    def run(tp, rngs):
        s = jax.vmap(env.reset)(tp, rngs)

        def body(s, _):
            return jax.vmap(env.step, in_axes=(0, None))(s, a), None

        s, _ = jax.lax.scan(body, s, None, length=steps)
        return s.metrics.faithful_success

    with W.gc_paused(env.impl):
        t0 = time.perf_counter()
        jax.block_until_ready(run(tp, rngs))
        compile_s = time.perf_counter() - t0
    with W.gc_paused(env.impl):
        t0 = time.perf_counter()
        jax.block_until_ready(run(tp, rngs))
        dt = time.perf_counter() - t0
    return {
        "batch": batch,
        "seconds": dt,
        "compile_s": compile_s,
        "control_steps_per_s": batch * steps / dt,
    }


def bench_c(scene: C.Scene, params, batch: int, steps: int, threads: int) -> dict:
    task = jax.tree.map(lambda x: np.asarray(x)[0], params)
    m = host_model(scene, task)
    env = Env(scene)
    s = env.reset(jax.tree.map(jnp.asarray, task), jax.random.PRNGKey(0))
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(s.data.qpos)
    d.ctrl[:] = np.asarray(s.data.ctrl)
    mujoco.mj_forward(m, d)
    nphys = steps * C.SUBSTEPS
    # single thread, one trial (the per-trial cost; a batch is batch x this)
    d1 = mujoco.MjData(m)
    mujoco.mj_copyData(d1, m, d)
    t0 = time.perf_counter()
    for _ in range(nphys):
        mujoco.mj_step(m, d1)
    single = time.perf_counter() - t0
    # multithreaded rollout over the batch
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state0, spec)
    init = np.tile(state0, (batch, 1))
    ctrl = np.tile(np.asarray(d.ctrl), (batch, nphys, 1))
    datas = [mujoco.MjData(m) for _ in range(threads)]
    with mj_rollout.Rollout(nthread=threads) as r:
        r.rollout(m, datas, init[:1], ctrl[:1, :10])  # warm-up
        t0 = time.perf_counter()
        r.rollout(m, datas, init, ctrl)
        multi = time.perf_counter() - t0
    return {
        "batch": batch,
        "single_thread_control_steps_per_s": steps / single,
        "rollout_threads": threads,
        "rollout_control_steps_per_s": batch * steps / multi,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", default="libero_cf_spatial")
    ap.add_argument("--batches", default="1,16,64,256")
    ap.add_argument("--steps", type=int, default=20, help="control steps per timed call")
    ap.add_argument(
        "--c-batch", type=int, default=None, help="batch for mujoco.rollout (default: largest)"
    )
    ap.add_argument(
        "--impl",
        choices=("jax", "warp"),
        default="jax",
        help="the env's physics: MJX's JAX backend or MuJoCo Warp (needs warp-lang)",
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.impl == "warp":
        from mjx_cf.env.warp_backend import WarpUnavailableError, require_warp

        gpu_memory = W.share_gpu_memory()  # before anything starts JAX's backend
        try:
            require_warp()
        except WarpUnavailableError as e:
            ap.error(str(e))
    tasks = get_suite(args.suite)
    key = C.merge_keys([C.bucket_key(t) for t in tasks])[0]
    scene = C.build_scene(key)
    params = C.stack_params([C.task_params(scene, t, i) for i, t in enumerate(tasks)])
    batches = [int(b) for b in args.batches.split(",")]
    # Warp's contact pool is sized for the batch: one env per batch size
    rows = [
        bench_mjx(
            Env(scene, impl=args.impl, warp_worlds=b),
            params,
            b,
            args.steps,
        )
        for b in batches
    ]
    threads = os.cpu_count() or 1
    c = bench_c(scene, params, args.c_batch or max(batches), args.steps, threads)
    dev = jax.devices()[0]
    out = {
        "benchmark": "env_throughput",
        "command": command_line("benchmarks.env_throughput", argv),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "device": f"{dev.platform}:{dev.device_kind}",
        "host": host_cpu(),
        "versions": {
            "jax": jax.__version__,
            "mujoco": mujoco.__version__,
            "python": platform.python_version(),
        },
        "suite": args.suite,
        "bucket": key.name,
        "impl": args.impl,
        "warp_graph_mode": W.graph_mode_name() if args.impl == "warp" else None,
        "xla_gpu_memory": gpu_memory if args.impl == "warp" else None,
        "substeps": C.SUBSTEPS,
        "timestep": C.TIMESTEP,
        "mjx": rows,
        "c_mujoco": c,
    }
    print(
        f"# env throughput, {args.suite} bucket {key.name}, physics {args.impl}, device {out['device']}, {out['date']}"
    )
    print(f"{'batch':>7s} {'MJX ctrl steps/s':>17s} {'compile s':>10s}")
    for r in rows:
        print(f"{r['batch']:7d} {r['control_steps_per_s']:17,.0f} {r['compile_s']:10.1f}")
    print(
        f"C MuJoCo: single thread {c['single_thread_control_steps_per_s']:,.0f} ctrl steps/s; "
        f"mujoco.rollout x{c['rollout_threads']} threads, batch {c['batch']}: {c['rollout_control_steps_per_s']:,.0f} ctrl steps/s"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
