"""The batched pure environment: `reset(task, rng) -> State`, `step(state, action) -> State`.

Write the unbatched thing and `vmap` it: both functions act on one trial; `Env` closes over the
compiled `Scene` (static), and everything per trial (the task's traced params, the physics state,
the grounding latches) is in the frozen `State` pytree, changed only with `.replace`.

Episode semantics (LIBERO-CF): fixed horizon; the episode "ends" as soon as any faithful or biased
goal holds — from then on the metrics are frozen (`done`), the physics keeps running so the batch
stays rectangular.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_cf.env import warp_backend
from mjx_cf.grounding import contacts, predicates
from mjx_cf.scenes import gripper
from mjx_cf.scenes.compile import (
    NUM_FEATURES,
    NUM_TOKENS,
    PARK_XY,
    SUBSTEPS,
    Scene,
    TaskParams,
    num_tokens,
    task_model,
)

ACTION_DIM = 7


@struct.dataclass
class Metrics:
    """Per-trial grounding and success latches."""

    touched: jax.Array  # bool[num_targets] ever touched by a finger (while not done)
    first_touched: jax.Array  # i32 first touch target, -1 none
    first_touch_step: jax.Array  # i32, -1 none
    grasp_pos: jax.Array  # f32[3] grip position at the first touch (NaN none)
    faithful_grounding: jax.Array  # bool
    biased_grounding: jax.Array  # bool
    faithful_success: jax.Array  # bool
    biased_success: jax.Array  # bool
    faithful_success_step: jax.Array  # i32
    biased_success_step: jax.Array  # i32
    # i32: the most faithful-goal atoms that held at once (LIBERO-10's two-step goals: 1 = half)
    faithful_subgoals: jax.Array
    invalid: jax.Array  # bool: a NaN/inf action or physics state was seen (while not done)


@struct.dataclass
class State:
    task: TaskParams
    data: mjx.Data
    step: jax.Array  # i32 control steps taken
    done: jax.Array  # bool: a faithful or biased goal has held
    metrics: Metrics
    token_perm: jax.Array  # i32[NUM_TOKENS] order of the observation tokens (random per trial)
    touch_now: jax.Array  # bool[2, num_targets] per-finger contacts after the last step


class ActionError(ValueError):
    """An action of the wrong shape or dtype (raised outside jit)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """A LIBERO-CF environment over one compiled bucket.

    `impl` picks the physics: "jax" (MJX's JAX backend, the default) or "warp" (MuJoCo Warp, GPU;
    needs warp-lang; see `env.warp_backend`). Both give the same State layout except `data`.
    """

    scene: Scene
    substeps: int = SUBSTEPS
    impl: str = "jax"
    warp_worlds: int = (
        0  # trials per vmapped call: sizes Warp's contact pool (impl="jax" ignores it)
    )

    def __post_init__(self):
        if self.impl not in ("jax", "warp"):
            raise ValueError(f"Env impl must be 'jax' or 'warp', got {self.impl!r}")
        if self.impl == "warp":
            warp_backend.require_warp()
            self._warp  # noqa: B018  (builds the Warp model now: a bad warp_worlds fails here)

    @functools.cached_property
    def _warp(self) -> warp_backend.WarpPhysics:
        return warp_backend.WarpPhysics.build(self.scene, self.warp_worlds)

    def _model(self, task: TaskParams) -> mjx.Model:
        if self.impl == "warp":
            return self._warp.task_model(task)
        return task_model(self.scene, task)

    def _touch(self, data) -> jax.Array:
        """bool[2, num_targets]: per-finger touch flags of the physics state."""
        sc = self.scene
        if self.impl == "warp":
            return self._warp.touch_per_finger(data)
        return contacts.finger_touch_per_finger(
            data, sc.geom_owner, sc.finger_geoms, sc.num_targets
        )

    # ----------------------------------------------------------------- reset
    def reset(self, task: TaskParams, rng: jax.Array) -> State:
        """Samples an initial state of `task` from `rng` (deterministic in (task, rng)).

        Objects are placed uniformly in their BDDL region (xy box, yaw range) or on top of their
        support object; stacking is resolved in three vectorized passes (depth <= 3), so there is no
        rejection loop under vmap. Absent slots are parked far away.
        """
        sc = self.scene
        S = sc.num_slots
        k_xy, k_yaw, k_perm, k_stack = jax.random.split(rng, 4)
        m = task_model(sc, task)
        h = task.size[:, 2]
        park = jnp.stack([PARK_XY[0] + 0.3 * jnp.arange(S), jnp.full(S, PARK_XY[1]), h / 2], axis=1)
        unit_quat = jnp.tile(jnp.array([1.0, 0, 0, 0]), (S, 1))
        qpos = jnp.asarray(sc.mj_model.qpos0, jnp.float32)
        qpos = qpos.at[sc.gripper_qpos].set(jnp.asarray(gripper.home_qpos()))
        idx = jnp.asarray(sc.slot_qpos)[:, None] + jnp.arange(7)[None, :]
        qpos = qpos.at[idx].set(jnp.concatenate([park, unit_quat], axis=1))
        if len(sc.art_names):
            lo, hi = jnp.asarray(sc.art_range[:, 0]), jnp.asarray(sc.art_range[:, 1])
            qpos = qpos.at[jnp.asarray(sc.art_qpos)].set(lo + task.art_init * (hi - lo))
        data = mjx.make_data(m).replace(qpos=qpos)
        data = mjx.kinematics(m, data)  # world poses of the region bodies (drawers opened)
        reg = task.place_region
        box = task.region_xy_box[reg]  # [S, 4] placement box in the region body's frame
        # draws by each slot's row in the task's own bucket (`TaskParams.slot_draw`): the same
        # states in a union of buckets (a prefix of a larger draw is the smaller draw)
        u = jax.random.uniform(k_xy, (S, 2))[task.slot_draw]
        local = jnp.concatenate(
            [box[:, :2] + u * (box[:, 2:] - box[:, :2]), task.region_center[reg, 2:3]], axis=1
        )
        body = task.region_body[reg]
        world = data.xpos[body] + jnp.einsum("sij,sj->si", data.xmat[body], local)
        xy_region, z_surface = world[:, :2], world[:, 2]
        yaw = task.place_yaw[:, 0] + jax.random.uniform(k_yaw, (S,))[task.slot_draw] * (
            task.place_yaw[:, 1] - task.place_yaw[:, 0]
        )
        draw = jax.random.uniform(k_stack, (S, 2), minval=-1.0, maxval=1.0)
        jitter = 0.004 * draw[task.slot_draw]
        sup = jnp.clip(task.place_support, 0)
        on_obj = task.place_support >= 0
        xy, z = xy_region, z_surface + h / 2
        for _ in range(3):  # resolve stacks bottom-up (depth <= 3), no rejection loop
            xy = jnp.where(on_obj[:, None], xy[sup] + jitter, xy_region)
            z = jnp.where(on_obj, z[sup] + h[sup] / 2 + h / 2, z_surface + h / 2)
        pos = jnp.where(task.present[:, None], jnp.concatenate([xy, z[:, None]], axis=1), park)
        quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(S), jnp.zeros(S), jnp.sin(yaw / 2)], axis=1)
        qpos = qpos.at[idx].set(jnp.concatenate([pos, quat], axis=1))
        data = data.replace(qpos=qpos, ctrl=jnp.asarray(gripper.home_qpos()))
        data = mjx.forward(m, data)
        if self.impl == "warp":  # placed with the JAX backend, simulated by Warp from here
            data = self._warp.from_jax(self._model(task), data)
        nt = sc.num_targets
        metrics = Metrics(
            touched=jnp.zeros(nt, bool),
            first_touched=jnp.int32(-1),
            first_touch_step=jnp.int32(-1),
            grasp_pos=jnp.full(3, jnp.nan, jnp.float32),
            faithful_grounding=jnp.bool_(False),
            biased_grounding=jnp.bool_(False),
            faithful_success=jnp.bool_(False),
            biased_success=jnp.bool_(False),
            faithful_success_step=jnp.int32(-1),
            biased_success_step=jnp.int32(-1),
            faithful_subgoals=jnp.int32(0),
            invalid=jnp.bool_(False),
        )
        touch = self._touch(data)
        return State(
            task=task,
            data=data,
            step=jnp.int32(0),
            done=jnp.bool_(False),
            metrics=metrics,
            token_perm=jax.random.permutation(k_perm, NUM_TOKENS).astype(jnp.int32),
            touch_now=touch,
        )

    # ------------------------------------------------------------------ step
    def step(self, state: State, action: jax.Array) -> State:
        """Applies one 20 Hz control step (a LIBERO 7-D delta EE action in [-1, 1]).

        A NaN/inf action marks the trial invalid and is replaced by a no-op, so it never
        corrupts the batch. Metrics are latched only while not done.

        Raises:
          ActionError: (outside jit) the action is not a float array of shape (7,).
        """
        action = jnp.asarray(action)
        if action.shape != (ACTION_DIM,) or not jnp.issubdtype(action.dtype, jnp.floating):
            raise ActionError(
                f"action must be a float array of shape ({ACTION_DIM},) for one trial (vmap for a batch); "
                f"got shape {action.shape} dtype {action.dtype}"
            )
        sc = self.scene
        bad = ~jnp.all(jnp.isfinite(action))
        noop = jnp.array([0, 0, 0, 0, 0, 0, -1], jnp.float32)
        action = jnp.where(bad, noop, jnp.clip(action, -1.0, 1.0))
        m = self._model(state.task)
        qg = state.data.qpos[sc.gripper_qpos]
        ctrl = gripper.action_to_ctrl(qg, action)
        data = state.data.replace(ctrl=ctrl)

        def substep(d, _):
            return mjx.step(m, d), None

        data, _ = jax.lax.scan(substep, data, None, length=self.substeps)
        nan_state = ~jnp.all(jnp.isfinite(data.qpos))
        if self.impl == "warp":
            data = self._warp.keep_finite(data, state.data, nan_state)
        else:
            data = jax.tree.map(lambda new, old: jnp.where(nan_state, old, new), data, state.data)
        step = state.step + 1
        touch = self._touch(data)
        metrics = self._update_metrics(state, data, touch.any(axis=0), step, bad | nan_state)
        holds = predicates.evaluate_each(
            state.task, data.xpos, data.xmat, jnp.asarray(sc.slot_body), self.art_state(data)
        )
        goals = predicates.goals_hold(state.task, holds)
        done = state.done | goals[0] | goals[1]
        live = ~state.done
        metrics = metrics.replace(
            faithful_success=metrics.faithful_success | (live & goals[0]),
            biased_success=metrics.biased_success | (live & goals[1]),
            faithful_success_step=jnp.where(
                live & goals[0] & (metrics.faithful_success_step < 0),
                step,
                metrics.faithful_success_step,
            ),
            biased_success_step=jnp.where(
                live & goals[1] & (metrics.biased_success_step < 0),
                step,
                metrics.biased_success_step,
            ),
            faithful_subgoals=jnp.where(
                live,
                jnp.maximum(
                    metrics.faithful_subgoals, predicates.atoms_holding(state.task, holds)[0]
                ),
                metrics.faithful_subgoals,
            ),
        )
        return state.replace(data=data, step=step, done=done, metrics=metrics, touch_now=touch)

    def _update_metrics(self, state: State, data, touch, step, bad) -> Metrics:
        mt = state.metrics
        live = ~state.done
        touch = touch & live
        new_touched = mt.touched | touch
        first_now = (mt.first_touched < 0) & jnp.any(touch)
        # lowest-index target among those touched this step (ties are simultaneous touches)
        first_idx = jnp.argmax(touch).astype(jnp.int32)
        grip = data.qpos[self.scene.gripper_qpos[:3]]

        # grounding is on root objects: touching a drawer (an articulation) touches its cabinet
        root = jnp.asarray(self.scene.target_root)
        rooted = jnp.zeros(new_touched.shape, jnp.int32).at[root].max(new_touched.astype(jnp.int32))
        touched_root = new_touched | (rooted > 0)

        def hit(targets):
            valid = targets >= 0
            return jnp.any(valid & touched_root[jnp.clip(targets, 0)])

        return mt.replace(
            touched=new_touched,
            first_touched=jnp.where(first_now, first_idx, mt.first_touched),
            first_touch_step=jnp.where(first_now, step, mt.first_touch_step),
            grasp_pos=jnp.where(first_now, grip, mt.grasp_pos),
            faithful_grounding=hit(state.task.targets[0]),
            biased_grounding=hit(state.task.targets[1]),
            invalid=mt.invalid | (bad & live),
        )

    # ----------------------------------------------------------- observation
    def art_state(self, data) -> jax.Array:
        """f32[NA] articulation states normalized to [0, 1]."""
        sc = self.scene
        if not len(sc.art_names):
            return jnp.zeros(0, jnp.float32)
        q = data.qpos[jnp.asarray(sc.art_qpos)]
        lo, hi = jnp.asarray(sc.art_range[:, 0]), jnp.asarray(sc.art_range[:, 1])
        return jnp.clip((q - lo) / (hi - lo), 0.0, 1.0)

    def observe(self, state: State) -> dict:
        """The policy's observation pytree (see DESIGN.md): proprio, object tokens, mask."""
        sc = self.scene
        d = state.data
        task = state.task
        S, NF = sc.num_slots, len(sc.fixture_names)
        if S + NF > NUM_TOKENS:
            raise ValueError(f"bucket {sc.key.name} has {S + NF} tokens > NUM_TOKENS={NUM_TOKENS}")
        qg = d.qpos[sc.gripper_qpos]
        pos = d.xpos[sc.slot_body]
        quat = d.xquat[sc.slot_body]
        yaw = 2 * jnp.arctan2(quat[:, 3], quat[:, 0])
        slot_feat = jnp.concatenate(
            [
                pos,
                jnp.cos(yaw)[:, None],
                jnp.sin(yaw)[:, None],
                task.size,
                task.rgb,
                task.shape,
                jnp.zeros((S, 1)),
            ],
            axis=1,
        )
        slot_feat = slot_feat * task.present[:, None]
        arts = self.art_state(d)
        fart = jnp.where(
            jnp.asarray(sc.fixture_art) >= 0,
            arts[jnp.clip(jnp.asarray(sc.fixture_art), 0)] if len(sc.art_names) else 0.0,
            0.0,
        )
        fshape = jnp.zeros((NF, 4)).at[:, 3].set(1.0)
        fquat = d.xquat[sc.fixture_body]
        fyaw = 2 * jnp.arctan2(fquat[:, 3], fquat[:, 0])
        fix_feat = jnp.concatenate(
            [
                d.xpos[sc.fixture_body],
                jnp.cos(fyaw)[:, None],
                jnp.sin(fyaw)[:, None],
                jnp.asarray(sc.fixture_size),
                jnp.asarray(sc.fixture_rgb),
                fshape,
                jnp.reshape(fart, (NF, 1)),
            ],
            axis=1,
        )
        # [slots, fixtures, zero tokens] in the order of the task's own bucket (`token_src`:
        # the identity unless the bucket is a union; then its parked fixtures are left out)
        pad = NUM_TOKENS - S - NF + 1
        feats = jnp.concatenate([slot_feat, fix_feat, jnp.zeros((pad, NUM_FEATURES))], axis=0)
        mask = jnp.concatenate([task.present, task.fixture_present, jnp.zeros(pad, bool)])
        feats, mask = feats[task.token_src], mask[task.token_src]
        perm = state.token_perm
        return {
            "proprio": gripper.proprio(qg),
            "objects": feats[perm].astype(jnp.float32),
            "object_mask": mask[perm],
        }


def num_tokens_used(scene: Scene) -> int:
    return num_tokens(scene.key)


__all__ = ["Env", "State", "Metrics", "ActionError", "num_tokens_used", "np"]
