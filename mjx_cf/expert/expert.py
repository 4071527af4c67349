"""A scripted, waypoint-based expert written as a pure function of the env State.

Stateless: the phase is read off the physical state every step (which goal predicate is the first
one not yet holding, whether both fingers touch its subject, where the gripper is), so the expert
runs batched on device, recovers from slips by itself, and needs no memory between steps.

Primitives, chosen from the encoded goal predicates of `row` (0 = faithful, 1 = biased):
  on / in  -> pick the subject (solid: across its narrow side; open container: its near wall),
              carry it above the destination, lower it, release;
  open     -> grasp the drawer handle from above, pull it out;
  close    -> push the drawer front in with closed fingers.
When every predicate holds the gripper opens and backs off upwards.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env, State
from mjx_cf.grounding import predicates
from mjx_cf.scenes import gripper, templates

HOVER = 0.07  # metres above the grasp point while approaching
TRAVEL_CLEARANCE = 0.05  # object bottom above the destination surface while carrying
TRAVEL_FLOOR = 0.25  # and never lower than this (clears drawers, the cabinet top, tall objects)
XY_TOL = 0.008
Z_TOL = 0.008
YAW_TOL = 0.08
RELEASE_GAP = 0.012  # open the fingers when the carried object's bottom is this close


def _wrap_half_turn(a):
    """Wraps an angle difference to [-pi/2, pi/2) (a parallel jaw is symmetric under pi)."""
    return (a + jnp.pi / 2) % jnp.pi - jnp.pi / 2


def _toward(ee, target, yaw, target_yaw, grip_cmd, gain=1.0):
    d = (target - ee) / gripper.POS_SCALE * gain
    dyaw = _wrap_half_turn(target_yaw - yaw) / gripper.ROT_SCALE
    return jnp.concatenate([jnp.clip(d, -1, 1), jnp.zeros(2), jnp.clip(dyaw, -1, 1)[None], grip_cmd[None]])


def _grasp_pose(env: Env, state: State, s):
    """Grasp point (world) and gripper yaw for slot s (traced index)."""
    sc = env.scene
    d = state.data
    body = jnp.asarray(sc.slot_body)[s]
    p = d.xpos[body]
    q = d.xquat[body]
    yaw_s = 2 * jnp.arctan2(q[3], q[0])
    size = state.task.size[s]
    is_container = jnp.asarray(
        np.array([t in ("open_container", "basket") for t in sc.slot_templates]), bool
    )[s]
    t = jnp.minimum(0.008, 0.1 * jnp.minimum(size[0], size[1]))
    c, si = jnp.cos(yaw_s), jnp.sin(yaw_s)
    wall_off = -(size[0] / 2 - t / 2)
    wall_xy = p[:2] + wall_off * jnp.stack([c, si])
    top = p[2] + size[2] / 2
    z_min = gripper.FINGER_TIP_BELOW_GRIP + 0.004
    z_container = top - 0.012
    z_solid = jnp.maximum(top - jnp.minimum(0.025, 0.5 * size[2]), z_min)
    xy = jnp.where(is_container, wall_xy, p[:2])
    z = jnp.maximum(jnp.where(is_container, z_container, z_solid), z_min)
    narrow_x = size[0] <= size[1]
    yaw = jnp.where(is_container | narrow_x, yaw_s, yaw_s + jnp.pi / 2)
    return jnp.concatenate([xy, z[None]]), yaw, p, top


def _destination(env: Env, state: State, k, row):
    """(xy centre, surface z) of predicate k's destination (a slot's top or a region)."""
    task = state.task
    d = state.data
    t_slot = task.pred_target_slot[row, k]
    t_reg = task.pred_target_region[row, k]
    ts = jnp.clip(t_slot, 0)
    body_t = jnp.asarray(env.scene.slot_body)[ts]
    slot_xy = d.xpos[body_t, :2]
    slot_top = d.xpos[body_t, 2] + task.size[ts, 2] / 2
    tr = jnp.clip(t_reg, 0)
    rb = task.region_body[tr]
    c = d.xpos[rb] + d.xmat[rb] @ task.region_center[tr]
    is_in = task.pred_op[row, k] == 2
    # "in" a region: aim for its floor; "on" a region: its surface
    reg_surface = jnp.where(is_in, c[2] - task.region_half[tr, 2] * 0.0, c[2])
    xy = jnp.where(t_slot >= 0, slot_xy, c[:2])
    surface = jnp.where(t_slot >= 0, slot_top, reg_surface)
    rim = jnp.where(t_slot >= 0, slot_top, c[2] + jnp.where(is_in, 2 * task.region_half[tr, 2], 0.0))
    return xy, surface, rim


def _pick_place(env: Env, state: State, k, row):
    sc = env.scene
    task = state.task
    qg = state.data.qpos[sc.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    s = jnp.clip(task.pred_subj[row, k], 0)
    g, g_yaw, p_s, top_s = _grasp_pose(env, state, s)
    grasped = state.touch_now[0, s] & state.touch_now[1, s]
    opening = (qg[4] + qg[5]) / (2 * gripper.FINGER_OPEN)
    open_cmd, close_cmd = jnp.float32(-1.0), jnp.float32(1.0)

    # --- not grasped: approach, descend, close
    hover = jnp.concatenate([g[:2], jnp.maximum(g[2] + HOVER, top_s + 0.03)[None]])
    xy_err = jnp.linalg.norm(ee[:2] - g[:2])
    yaw_err = jnp.abs(_wrap_half_turn(g_yaw - yaw))
    aligned = (xy_err < XY_TOL) & (yaw_err < YAW_TOL)
    low = ee[2] < hover[2] - 0.02
    at_grasp = aligned & (jnp.abs(ee[2] - g[2]) < Z_TOL)
    # far and low: rise first; far: go to hover; aligned: descend (open); at grasp: close
    rise = jnp.concatenate([ee[:2], hover[2:3]])
    approach_target = jnp.where((~aligned & low & (xy_err > 0.03))[None], rise, jnp.where(aligned[None], g, hover))
    half_closed = opening < 0.85
    # if the fingers are closed on nothing while not at the grasp pose, open them where we are
    a_approach = jnp.where(
        (half_closed & ~at_grasp)[None],
        _toward(ee, ee + jnp.array([0, 0, 0.02]), yaw, yaw, open_cmd),
        _toward(ee, approach_target, yaw, g_yaw, open_cmd),
    )
    a_close = _toward(ee, g, yaw, g_yaw, close_cmd)
    a_pick = jnp.where(at_grasp, a_close, a_approach)

    # --- grasped: lift, carry, lower, release
    dest_xy, surface, rim = _destination(env, state, k, row)
    bottom = p_s[2] - task.size[s, 2] / 2
    offset = ee[:2] - p_s[:2]
    goal_xy = dest_xy + offset
    travel_bottom = jnp.maximum(jnp.maximum(rim, surface) + TRAVEL_CLEARANCE, TRAVEL_FLOOR)
    dz_needed = travel_bottom - bottom
    far = jnp.linalg.norm(ee[:2] - goal_xy) > XY_TOL
    lift_target = jnp.concatenate([ee[:2], (ee[2] + jnp.maximum(dz_needed, 0.0) + 0.005)[None]])
    carry_target = jnp.concatenate([goal_xy, (ee[2] + jnp.maximum(dz_needed, 0.0))[None]])  # never descend before above the goal
    lower_target = jnp.concatenate([goal_xy, (ee[2] - (bottom - surface) + 0.004)[None]])
    need_lift = far & (dz_needed > 0.01)
    target = jnp.where(need_lift[None], lift_target, jnp.where(far[None], carry_target, lower_target))
    release = (~far) & (bottom - surface < RELEASE_GAP)
    a_carry = _toward(ee, target, yaw, yaw, jnp.where(release, open_cmd, close_cmd))
    return jnp.where(grasped, a_carry, a_pick)


def _articulate(env: Env, state: State, k, row):
    """Open (pull the handle) or close (push the front) a drawer-like articulation."""
    sc = env.scene
    task = state.task
    qg = state.data.qpos[sc.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    a_idx = jnp.clip(task.pred_subj[row, k], 0, max(len(sc.art_names) - 1, 0))
    body = jnp.asarray(sc.art_body)[a_idx]
    front = state.data.xpos[body]
    # the handle sits in front (-x) of the drawer body; its offset is read from the drawer geometry
    handle = front + jnp.array([-0.125, 0.0, 0.005])
    opening = task.pred_op[row, k] == OP_OPEN
    touching = state.touch_now[0, sc.num_slots + a_idx] & state.touch_now[1, sc.num_slots + a_idx]
    hover = handle + jnp.array([0.0, 0.0, HOVER])
    at_handle = jnp.linalg.norm(ee - handle) < 0.01
    aligned = jnp.linalg.norm(ee[:2] - handle[:2]) < XY_TOL
    a_reach = _toward(ee, jnp.where(aligned, handle, hover), yaw, 0.0, jnp.float32(-1.0))
    a_grab = _toward(ee, handle, yaw, 0.0, jnp.float32(1.0))
    a_pull = _toward(ee, ee + jnp.array([-0.05, 0.0, 0.0]), yaw, 0.0, jnp.float32(1.0))
    a_open = jnp.where(touching, a_pull, jnp.where(at_handle, a_grab, a_reach))
    push_from = handle + jnp.array([-0.04, 0.0, 0.0])
    behind = (ee[0] < handle[0] - 0.02) & (jnp.abs(ee[1] - handle[1]) < 0.02) & (jnp.abs(ee[2] - handle[2]) < 0.02)
    a_push = _toward(ee, ee + jnp.array([0.05, 0.0, 0.0]), yaw, 0.0, jnp.float32(1.0))
    a_go = _toward(ee, jnp.where(jnp.linalg.norm(ee[:2] - push_from[:2]) < XY_TOL, push_from, push_from + jnp.array([0, 0, HOVER])), yaw, 0.0, jnp.float32(1.0))
    a_close = jnp.where(behind, a_push, a_go)
    return jnp.where(opening, a_open, a_close)


OP_ON, OP_IN, OP_OPEN, OP_CLOSE = 1, 2, 3, 4


def expert_action(env: Env, state: State, row=0) -> jax.Array:
    """f32[7] the expert's action for this state, following goal row `row` (0 faithful, 1 biased).

    Args:
      env: the Env (static).
      state: one trial's State.
      row: traced int; 1 makes the expert execute the biased (training) task instead — used to test
        that the biased metrics fire.
    """
    sc = env.scene
    task = state.task
    d = state.data
    holds = predicates.evaluate_each(task, d.xpos, d.xmat, jnp.asarray(sc.slot_body), env.art_state(d))[row]
    valid = task.pred_op[row] > 0
    pending = valid & ~holds
    k = jnp.argmax(pending)
    all_done = ~jnp.any(pending)
    op = task.pred_op[row, k]
    a_pp = _pick_place(env, state, k, row)
    a_art = _articulate(env, state, k, row) if len(sc.art_names) else a_pp
    a = jnp.where((op == OP_OPEN) | (op == OP_CLOSE), a_art, a_pp)
    qg = d.qpos[sc.gripper_qpos]
    retreat = _toward(qg[:3], qg[:3] + jnp.array([0.0, 0.0, 0.05]), qg[3], qg[3], jnp.float32(-1.0))
    return jnp.where(all_done, retreat, a).astype(jnp.float32)


__all__ = ["expert_action", "templates"]
