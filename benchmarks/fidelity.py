"""MJX vs C MuJoCo from identical states on every bucket of LIBERO-CF, and the touch agreement.

    python -m benchmarks.fidelity --trials 1 --steps 40 --json fidelity.json          # CPU
    python -m benchmarks.fidelity --trials 2 --steps 40 --buckets 2 --json fidelity.json   # GPU

Per topology bucket of the suites (the evaluator's buckets: `evaluate.runner.group_by_bucket`):
the scripted expert (`expert.expert_action`) drives the batched MJX env for `--steps` control
steps after `--wait-steps` no-op steps, recording the full physics state before every control
step (qpos, qvel, qacc_warmstart) and the control it applied. Then C MuJoCo (`mujoco.mj_step`,
float64) on `grounding.parity.host_model` (the same MjModel carrying that task's geometry):

  1 step    from every recorded MJX state, one control step (10 physics steps) with the same
            control; deviation from MJX's next state, max (and median) over states
  N steps   from the first recorded state, open loop with MJX's recorded controls; deviation
            after N control steps (contact-rich trajectories diverge: this is the upper end)

and the touch flags of the MJX contact accessor vs C MuJoCo's contact list on `--parity-states`
sampled recorded states (`grounding.parity.touch_agreement`, the check behind
`python -m mjx_cf.scenes check`). Deviations: max |qpos| (m or quaternion units), max |qvel|,
and the max object position error (m, over present object slots).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from benchmarks import _common as B
from mjx_cf.env.env import Env
from mjx_cf.evaluate.rollout import NOOP
from mjx_cf.evaluate.runner import group_by_bucket, trial_rng
from mjx_cf.expert.expert import expert_action
from mjx_cf.grounding.parity import host_model, touch_agreement
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite


def record_expert(scene, tasks, trials: int, steps: int, wait_steps: int, seed: int):
    """MJX expert trajectories: per trial the state before each control step and its control."""
    env = Env(scene)
    params = C.stack_params([C.task_params(scene, t, i) for i, t in enumerate(tasks)])
    index = jnp.asarray([t.index for t in tasks])

    def one(ti, trial):
        task = jax.tree.map(lambda x: x[ti], params)
        s = env.reset(task, trial_rng(seed, index[ti], trial))
        noop = jnp.tile(jnp.asarray(NOOP, jnp.float32), (wait_steps, 1))
        s, _ = jax.lax.scan(lambda s, a: (env.step(s, a), None), s, noop)

        def body(s, _):
            nxt = env.step(s, expert_action(env, s, 0))
            return nxt, (s.data.qpos, s.data.qvel, s.data.qacc_warmstart, nxt.data.ctrl)

        last, (qpos, qvel, warm, ctrl) = jax.lax.scan(body, s, None, length=steps)
        # states 0..steps (steps + 1 of them), controls 0..steps-1
        qpos = jnp.concatenate([qpos, last.data.qpos[None]])
        qvel = jnp.concatenate([qvel, last.data.qvel[None]])
        return qpos, qvel, warm, ctrl

    ti = np.repeat(np.arange(len(tasks), dtype=np.int32), trials)
    tr = np.tile(np.arange(trials, dtype=np.int32), len(tasks))
    t0 = time.perf_counter()
    out = jax.device_get(jax.jit(jax.vmap(one))(jnp.asarray(ti), jnp.asarray(tr)))
    return out, ti, params, time.perf_counter() - t0


def compare_c(scene, params, ti, rec, substeps: int) -> dict:
    """C MuJoCo from the recorded MJX states: 1-step and open-loop N-step deviations."""
    qpos, qvel, warm, ctrl = rec
    n_traj, n_states, _ = qpos.shape
    steps = n_states - 1
    host_params = jax.tree.map(np.asarray, params)
    obj_idx = (
        np.asarray(scene.slot_qpos)[:, None] + np.arange(3)[None, :]
    )  # [S, 3] object xyz in qpos
    one_q, one_v, one_obj, worst_q, worst_v = [], [], [], [], []
    m0 = scene.mj_model
    qpos_joint = np.searchsorted(m0.jnt_qposadr, np.arange(m0.nq), side="right") - 1
    dof_joint = np.asarray(m0.dof_jntid)
    curve_q, curve_v, curve_obj = [], [], []
    models, one_worst = {}, []
    t0 = time.perf_counter()
    for i in range(n_traj):
        task = jax.tree.map(lambda x, k=int(ti[i]): x[k], host_params)
        m = models.setdefault(int(ti[i]), host_model(scene, task))
        present = np.asarray(task.present)
        d = mujoco.MjData(m)

        def set_state(t, d=d, i=i):
            d.qpos[:] = qpos[i, t]
            d.qvel[:] = qvel[i, t]
            d.qacc_warmstart[:] = warm[i, t]
            d.time = 0.0

        def control_step(t, d=d, m=m, i=i):
            d.ctrl[:] = ctrl[i, t]
            for _ in range(substeps):
                mujoco.mj_step(m, d)

        def deviation(t, d=d, i=i, present=present):
            dq = np.abs(d.qpos - qpos[i, t])
            dv = np.abs(d.qvel - qvel[i, t])
            dobj = np.linalg.norm(d.qpos[obj_idx] - qpos[i, t][obj_idx], axis=1)
            worst_q.append(int(qpos_joint[dq.argmax()]))
            worst_v.append(int(dof_joint[dv.argmax()]))
            return dq.max(), dv.max(), float(dobj[present].max()) if present.any() else 0.0

        for t in range(steps):  # one control step from every recorded state
            set_state(t)
            control_step(t)
            q, v, o = deviation(t + 1)
            one_worst.append((q, worst_q[-1], v, worst_v[-1]))
            one_q.append(q)
            one_v.append(v)
            one_obj.append(o)
        set_state(0)  # open loop from the first state with MJX's controls
        cq, cv, co = [], [], []
        for t in range(steps):
            control_step(t)
            q, v, o = deviation(t + 1)
            cq.append(q)
            cv.append(v)
            co.append(o)
        curve_q.append(cq)
        curve_v.append(cv)
        curve_obj.append(co)
    c_s = time.perf_counter() - t0
    curve_q, curve_v, curve_obj = (
        np.max(np.asarray(c), axis=0) for c in (curve_q, curve_v, curve_obj)
    )
    marks = sorted({1, 5, 10, steps} & set(range(1, steps + 1)))
    return {
        "one_step": {
            "states": len(one_q),
            "max_dqpos": float(np.max(one_q)),
            "median_dqpos": float(np.median(one_q)),
            "max_dqvel": float(np.max(one_v)),
            "median_dqvel": float(np.median(one_v)),
            "p99_dqpos": float(np.percentile(one_q, 99)),
            "p99_dqvel": float(np.percentile(one_v, 99)),
            "max_object_pos_err_m": float(np.max(one_obj)),
            "median_object_pos_err_m": float(np.median(one_obj)),
            "worst_qpos_joint": _joint_name(m0, max(one_worst)[1]),
            "worst_qvel_joint": _joint_name(m0, max(one_worst, key=lambda w: w[2])[3]),
        },
        "n_steps": {
            "steps": steps,
            "max_dqpos": float(curve_q[-1]),
            "max_dqvel": float(curve_v[-1]),
            "max_object_pos_err_m": float(curve_obj[-1]),
            "curve": {
                str(k): {
                    "dqpos": float(curve_q[k - 1]),
                    "dqvel": float(curve_v[k - 1]),
                    "obj_m": float(curve_obj[k - 1]),
                }
                for k in marks
            },
        },
        "c_seconds": c_s,
    }


def _joint_name(m, j: int) -> str:
    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
    return name or f"joint {j}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--suites", default="all", help="comma list or 'all' (the five LIBERO-CF suites)"
    )
    ap.add_argument("--trials", type=int, default=1, help="expert trials per task")
    ap.add_argument("--steps", type=int, default=40, help="expert control steps recorded (N)")
    ap.add_argument("--wait-steps", type=int, default=10)
    ap.add_argument(
        "--parity-states", type=int, default=200, help="states sampled for the touch check"
    )
    ap.add_argument("--buckets", type=int, default=0, help="first K buckets only (0: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    suites = B.parse_suites(args.suites)
    tasks = [t for s in suites for t in get_suite(s)]
    groups = group_by_bucket(tasks)
    groups = groups[: args.buckets] if args.buckets else groups
    rep = B.Report("fidelity", "benchmarks.fidelity", argv, args.json, vars(args))
    print(f"# fidelity: {len(groups)} buckets of {', '.join(suites)}, device {rep['device']}")
    rows = []
    for key, group in groups:
        scene = C.build_scene(key)
        with B.compile_events() as log:
            rec, ti, params, mjx_s = record_expert(
                scene, group, args.trials, args.steps, args.wait_steps, args.seed
            )
        dev = compare_c(scene, params, ti, rec, C.SUBSTEPS)
        qpos, qvel = rec[0], rec[1]
        rng = np.random.default_rng(args.seed)
        n_traj, n_states = qpos.shape[:2]
        pick = rng.choice(
            n_traj * n_states, size=min(args.parity_states, n_traj * n_states), replace=False
        )
        traj, state = np.divmod(pick, n_states)
        tasks_of = jax.tree.map(lambda x, rows=ti[traj]: np.asarray(x)[rows], params)
        t0 = time.perf_counter()
        ag = touch_agreement(scene, tasks_of, qpos[traj, state], qvel[traj, state])
        entry = {
            "bucket": key.name,
            "suites": sorted({t.suite for t in group}),
            "tasks": len(group),
            "trials": n_traj,
            "mjx_seconds_incl_compile": mjx_s,
            "mjx_compile_s": log.compile_s + log.trace_s + log.lower_s,
            **dev,
            "touch": {
                "states": ag.states,
                "agree": ag.agree,
                "rate": ag.rate,
                "flags": ag.flags,
                "flag_agree": ag.flag_agree,
                "mjx_touches": ag.mjx_touches,
                "c_touches": ag.c_touches,
                "seconds": time.perf_counter() - t0,
            },
        }
        rep.append("buckets", entry)
        o, nst = entry["one_step"], entry["n_steps"]
        rows.append(
            [
                key.name,
                ",".join(s.replace("libero_cf_", "") for s in entry["suites"]),
                n_traj,
                f"{o['median_dqpos']:.1e} / {o['max_dqpos']:.1e}",
                f"{o['median_dqvel']:.1e} / {o['max_dqvel']:.1e}",
                f"{o['max_object_pos_err_m']:.1e}",
                nst["max_dqpos"],
                nst["max_dqvel"],
                nst["max_object_pos_err_m"],
                f"{ag.agree}/{ag.states} ({100 * ag.rate:.1f}%)",
            ]
        )
        print(
            f"  {key.name}: {n_traj} trajectories, MJX {mjx_s:.1f} s incl. compile, C {dev['c_seconds']:.1f} s"
        )
    all_states = sum(b["touch"]["states"] for b in rep.doc.get("buckets", []))
    all_agree = sum(b["touch"]["agree"] for b in rep.doc.get("buckets", []))
    rep["touch_agreement_all"] = {
        "states": all_states,
        "agree": all_agree,
        "rate": all_agree / max(all_states, 1),
    }
    rep.save(complete=True)
    B.print_table(
        f"MJX ({rep['device']}, float32) vs C MuJoCo (float64), expert, N = {args.steps} control steps",
        [
            "bucket",
            "suites",
            "traj",
            "1-step |dqpos| med / max",
            "1-step |dqvel| med / max",
            "1-step obj m max",
            "N-step |dqpos|",
            "N-step |dqvel|",
            "N-step obj m",
            "touch agree",
        ],
        rows,
    )
    print(
        f"touch flags agree on {all_agree}/{all_states} sampled states ({100 * all_agree / max(all_states, 1):.1f}%)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
