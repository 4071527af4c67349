"""Goal predicates On / In / Open / Close / TurnOn / TurnOff from body poses and joint values.

All functions are pure and traced: the predicate operands (which slot, which region) are arrays of
`TaskParams`, so tasks of one bucket share one program.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_cf.scenes.compile import OPS, TaskParams

ON_GAP = 0.02  # |bottom of subject - top of support| tolerated for "on", metres
OPEN_THRESHOLD = 0.6  # normalized articulation state above which a drawer counts as open
CLOSE_THRESHOLD = 0.1
TURNON_THRESHOLD = 0.5


def _to_frame(xpos, xmat, p):
    return xmat.T @ (p - xpos)


def on_slot(pos_s, size_s, pos_t, xmat_t, size_t) -> jax.Array:
    """Subject (centre pos_s, extents size_s) rests on top of target slot (pose, extents)."""
    d = _to_frame(pos_t, xmat_t, pos_s)
    inside_xy = (jnp.abs(d[0]) <= size_t[0] / 2) & (jnp.abs(d[1]) <= size_t[1] / 2)
    gap = (pos_s[2] - size_s[2] / 2) - (pos_t[2] + size_t[2] / 2)
    return inside_xy & (gap > -size_t[2]) & (gap < ON_GAP)


def on_region(pos_s, size_s, body_pos, body_mat, center, half) -> jax.Array:
    """Subject rests on a region: centre inside its xy box, bottom near the region's surface."""
    d = _to_frame(body_pos, body_mat, pos_s) - center
    inside_xy = (jnp.abs(d[0]) <= half[0]) & (jnp.abs(d[1]) <= half[1])
    bottom = d[2] - size_s[2] / 2
    return inside_xy & (bottom > -0.02) & (bottom < half[2] + ON_GAP)


def in_region(pos_s, body_pos, body_mat, center, half) -> jax.Array:
    """Subject's centre inside a region box."""
    d = _to_frame(body_pos, body_mat, pos_s) - center
    return jnp.all(jnp.abs(d) <= half + 1e-3)


def evaluate(task: TaskParams, xpos, xmat, slot_body, art_state) -> jax.Array:
    """bool[2]: (faithful goal holds, biased goal holds) — all listed predicates hold.

    See `evaluate_each` for the arguments.
    """
    return goals_hold(task, evaluate_each(task, xpos, xmat, slot_body, art_state))


def goals_hold(task: TaskParams, holds: jax.Array) -> jax.Array:
    """bool[2]: each goal's predicates (`evaluate_each`'s bool[2, P]) all hold; an empty goal never."""
    return jnp.all(holds, axis=1) & jnp.any(task.pred_op > 0, axis=1)


def atoms_holding(task: TaskParams, holds: jax.Array) -> jax.Array:
    """i32[2]: how many of each goal's (non-padding) predicates hold."""
    return jnp.sum(holds & (task.pred_op > 0), axis=1).astype(jnp.int32)


def evaluate_each(task: TaskParams, xpos, xmat, slot_body, art_state) -> jax.Array:
    """bool[2, P]: each predicate of the faithful (row 0) and biased (row 1) goals; padding is True.

    Args:
      task: the trial's TaskParams.
      xpos: f32[nbody, 3], xmat: f32[nbody, 3, 3] body poses.
      slot_body: i32[S] body id of each slot (static).
      art_state: f32[NA] normalized articulation states (0 closed .. 1 open / on).
    """
    slot_pos = xpos[slot_body]
    slot_mat = xmat[slot_body]
    na = art_state.shape[0]

    def one(op, subj, t_slot, t_reg):
        s = jnp.clip(subj, 0)
        ps, ss = slot_pos[s], task.size[s]
        ts = jnp.clip(t_slot, 0)
        tr = jnp.clip(t_reg, 0)
        rb = task.region_body[tr]
        on_s = on_slot(ps, ss, slot_pos[ts], slot_mat[ts], task.size[ts])
        on_r = on_region(ps, ss, xpos[rb], xmat[rb], task.region_center[tr], task.region_half[tr])
        in_r = in_region(ps, xpos[rb], xmat[rb], task.region_center[tr], task.region_half[tr])
        a = art_state[jnp.clip(subj, 0, max(na - 1, 0))] if na else jnp.float32(0)
        results = jnp.stack(
            [
                jnp.bool_(True),  # none
                jnp.where(t_slot >= 0, on_s, on_r),  # on
                jnp.where(t_slot >= 0, on_s, in_r),  # in
                a > OPEN_THRESHOLD,
                a < CLOSE_THRESHOLD,
                a > TURNON_THRESHOLD,
                a < TURNON_THRESHOLD,
            ]
        )
        return results[op]

    return jax.vmap(jax.vmap(one))(
        task.pred_op, task.pred_subj, task.pred_target_slot, task.pred_target_region
    )


assert OPS[1:] == ("on", "in", "open", "close", "turnon", "turnoff")
