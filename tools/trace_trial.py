"""Step through one policy trial beside the scripted expert: where it goes, what it commands and
what the expert would command on the same states.

    python tools/trace_trial.py --suite libero_goal --task 7 [--policy RUN] [--trial 0]
        [--seed 7] [--steps 120] [--every 4] [--out trace.npz]

The rollout is the sweep's (`evaluate.rollout.make_rollout`, no guidance, the same reset and
trial rng as ``python -m mjx_cf.sweep --seed S``), run unbatched: the trial the sweep scored, up to
float rounding of the batched policy call (tests/test_evaluator.py checks it); each printed row is
one control step: the grip point, the finger opening, the policy's executed action (translation
x20 = cm per step, gripper) and the expert's action at that state, and the first object touched.
A policy that hovers where the expert would close its fingers, or bobs up and down at a handle,
shows up here (docs/results/gpu_recipe_h200_2026-12-22/README.md).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env
from mjx_cf.evaluate import sweep as sweep_lib
from mjx_cf.evaluate.rollout import RolloutConfig, make_rollout
from mjx_cf.evaluate.runner import trial_rng
from mjx_cf.expert.expert import expert_action
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes import gripper
from mjx_cf.scenes.registry import get_suite


def trace(suite: str, task: int, policy: str | None, head: str, trial: int, seed: int, steps: int):
    """(task spec, metrics, per-step record dict of numpy arrays) of one trial."""
    tasks = get_suite(suite)
    if not 0 <= task < len(tasks):
        raise SystemExit(f"--task {task}: {suite} has tasks 0..{len(tasks) - 1}")
    spec = tasks[task]
    (unit,) = [
        u
        for u in sweep_lib.plan([suite], [head], ["none"], [1.0], trial + 1, 1, policy)
        if spec in u.batch.tasks
    ]
    apply, params = sweep_lib.guided_apply_for(unit, "final", "constant")
    batch = unit.batch
    env = Env(batch.scene)
    qpos = env.scene.gripper_qpos

    def record(s, a):
        qg = s.data.qpos[qpos]
        return {
            "grip_point": qg[:3],
            "opening": gripper.opening(qg),
            "action": a,
            "expert": expert_action(env, s, 0),
            "first_touched": s.metrics.first_touched,
        }

    cfg = RolloutConfig(max_steps=min(steps, spec.max_steps))
    rollout = make_rollout(env, apply, cfg, record=record)
    ti = batch.tasks.index(spec)
    task_params = jax.tree.map(lambda x: x[ti], batch.params)
    tokens = jnp.asarray(batch.tokens_for(unit.cond.config)[ti])
    rng = trial_rng(seed, spec.index, trial)
    metrics, _, rec = jax.jit(rollout)(params, task_params, tokens, rng, jnp.float32(1.0))
    names = sc_compile.target_names(batch.scene, spec)
    return spec, metrics, jax.tree.map(np.asarray, rec), names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", required=True)
    ap.add_argument("--task", type=int, required=True, help="task index within the suite")
    ap.add_argument("--policy", default=None, help="VLA checkpoint (default: the bundled one)")
    ap.add_argument("--head", default="l1")
    ap.add_argument("--trial", type=int, default=0)
    ap.add_argument("--seed", type=int, default=7, help="the sweep's --seed (default 7)")
    ap.add_argument("--steps", type=int, default=120, help="control steps after the wait")
    ap.add_argument("--every", type=int, default=4, help="print every k-th step")
    ap.add_argument("--out", default=None, help="also save the record as .npz")
    args = ap.parse_args(argv)
    spec, metrics, rec, names = trace(
        args.suite, args.task, args.policy, args.head, args.trial, args.seed, args.steps
    )
    print(f"{spec.suite}/{spec.index} {spec.instruction!r}, trial {args.trial}, seed {args.seed}")
    print(
        f"{'step':>4} {'x':>6} {'y':>6} {'z':>6} {'open':>5} | policy dx dy dz (cm) grip "
        f"| expert dx dy dz (cm) grip | touched"
    )
    for t in range(0, len(rec["opening"]), args.every):
        p, a, e = rec["grip_point"][t], rec["action"][t] * 5.0, rec["expert"][t] * 5.0
        ft = int(rec["first_touched"][t])
        print(
            f"{t:4d} {p[0]:6.3f} {p[1]:6.3f} {p[2]:6.3f} {rec['opening'][t]:5.2f} | "
            f"{a[0]:5.1f} {a[1]:5.1f} {a[2]:5.1f} {a[6] / 5:5.2f} | "
            f"{e[0]:5.1f} {e[1]:5.1f} {e[2]:5.1f} {e[6] / 5:5.2f} | "
            f"{names[ft] if 0 <= ft < len(names) else '-'}"
        )
    print(
        f"faithful grounding {bool(metrics.faithful_grounding)}, success "
        f"{bool(metrics.faithful_success)}; biased grounding {bool(metrics.biased_grounding)}"
    )
    if args.out:
        np.savez(args.out, **rec)
        print(f"record: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
