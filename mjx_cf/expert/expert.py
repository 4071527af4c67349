"""A scripted, waypoint-based expert written as a pure function of the env State.

Stateless: the phase is read off the physical state every step (which goal predicate comes next,
whether both fingers touch its subject, where the gripper, the subject and the articulation are),
so the expert runs batched on device, recovers from slips by itself, and needs no memory between
steps.

Execution order (chosen here, not by the goal's listed order): the first pending predicate of the
goal row, except that `close` predicates come last ("put the bowl in the drawer and close it"), and
an on/in predicate whose region sits behind a closed articulation (a drawer, the microwave door)
opens it first ("open the top drawer and put the bowl inside" lists only the `in`). A predicate is
pending until it holds and, for articulations, until the joint is well past the predicate's
threshold (a drawer is pushed fully shut).

Primitives:
  on / in   pick the subject (a solid across its narrow side — shifted along its long side or
            turned a little where an open finger would come down on a neighbour —, a handled
            object — mug, moka pot, frying pan — by its handle, an open container by its near
            wall), carry it above the destination (a slot's top or a region; several subjects
            for one region get separate spots), rotate it to fit a narrow fixture region (a caddy
            compartment, the rack's cradle, the basket), lower it and release. Regions reached
            through a side opening (the microwave) are entered horizontally, the grasped handle
            pointing out, and left the same way.
            A flat object too wide to grasp (the plate) is pushed with closed fingers instead,
            turned off its line for a while where the fingers have no room to come down behind
            it (the cabinet's drawer handle behind LIBERO-Goal's plate).
            A subject too tall to be `in` its region standing (its centre would stay above the
            region's box: a wine bottle in a drawer, which could not be closed over it either) is
            stood at the near end of the region's long axis and pushed over along it.
  open      drawer: hook the closed fingers behind the handle bar and pull it out.
  close     drawer: push the handle bar in; door: push its outer face along its arc.
  turnon /  grasp the knob bar and turn it with the gripper's yaw.
  turnoff
When every predicate is done the gripper opens and backs off upwards.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_cf.env.env import Env, State
from mjx_cf.grounding import predicates
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes import gripper, templates

OP_ON, OP_IN, OP_OPEN, OP_CLOSE, OP_TURNON, OP_TURNOFF = (
    sc_compile.OPS.index(o) for o in sc_compile.OPS[1:]
)
KIND_SLIDE, KIND_DOOR, KIND_KNOB = (templates.ART_KINDS.index(k) for k in ("slide", "door", "knob"))

HOVER = 0.07  # metres above the grasp point while approaching
TRAVEL_CLEARANCE = 0.05  # object bottom above the destination's rim while carrying
XY_TOL = 0.008
XY_TOL_FINE = 0.004  # handles, knob bars, hooks: the fingers pass within a few mm of something
Z_TOL = 0.008
YAW_TOL = 0.08
RELEASE_GAP = 0.012  # open the fingers when the carried object's bottom is this close
FIT_MARGIN = 0.006  # a footprint fits a region when it is this much smaller on each axis
SPOT_GAP = 0.012  # between two objects put in one region
FINGER_BLOCK_HALF = gripper.FINGER_HALF[1]  # closed fingers: half width across the closing axis
# the expert keeps pushing / turning until the normalized joint state is well past the predicate
DONE_OPEN, DONE_CLOSE, DONE_ON, DONE_OFF = 0.95, 0.03, 0.8, 0.2
GATE_OPEN = 0.7  # a gated region is reachable above this normalized opening (LIBERO: open at 0.875)
KNOB_GRIP = 0.25  # gripper command while lowering onto a knob: a 3 cm opening
KNOB_YAW_STEP = 0.3  # rad per step while turning
KNOB_YAW_TOL, KNOB_Z_TOL = 0.06, 0.006
# DART-noise-proof gates (the demos' translation noise moves the mount ~5 mm a step, more than
# XY_TOL_FINE): below the hover height the approach keeps going within NEAR_FACTOR x its
# tolerances, and fingers that have begun closing go on closing within CLOSING_FACTOR x them
NEAR_FACTOR, CLOSING_FACTOR = 2.0, 3.0
MISSED_OPENING = 0.05  # fingers closed this far on nothing: the grasp missed, open again
# bumped when the expert's behaviour changes: part of the demo cache's key (data.demos)
REVISION = 2
PULL_STEP = 0.02  # metres per step while pulling / pushing an articulation
CARRY_SPEED = 0.5  # of the full 5 cm per step: a wall grasp holds a bowl against this acceleration
OPEN_CMD, CLOSE_CMD = -1.0, 1.0
GRASP_CLEAR = 0.005  # the open fingers come down at least this far from a neighbour where they can
PUSH_TURN = 0.35  # rad: a push may go this much (or twice this) off its line to find room
PUSH_ROOM = 0.003  # the closed fingers come down behind a pushed subject this far from anything
GRASP_TILT = 0.12  # rad: a grasp across a solid may turn this much off its sides to get there


@dataclasses.dataclass(frozen=True)
class _Static:
    """Static per-scene tables (numpy) the expert indexes with traced slot / region / joint ids."""

    base_geom: np.ndarray  # i32[S]
    handle_geom: np.ndarray  # i32[S] (-1: containers)
    is_container: np.ndarray  # bool[S]
    region_entry: np.ndarray  # f32[R, 3] outward opening direction (body frame), 0 for none
    region_gate: np.ndarray  # i32[R] articulation index or -1
    region_clear: np.ndarray  # f32[R] clearance height (body frame) or NaN
    entry_regions: tuple[int, ...]  # fixed regions with a side opening
    art_kind: np.ndarray  # i32[NA]
    art_handle: np.ndarray  # f32[NA, 3]
    art_normal: np.ndarray  # f32[NA, 3]
    art_lateral: np.ndarray  # f32[NA, 3]
    art_depth: np.ndarray  # f32[NA]
    art_gap: np.ndarray  # f32[NA]
    art_clear: np.ndarray  # f32[NA]
    overhangs: tuple[tuple[int, tuple[float, ...]], ...]  # (articulation, footprint) of drawers
    fixture_boxes: np.ndarray  # i32[G] box geoms of the fixtures the fingers collide with


@functools.cache
def _static(scene: sc_compile.Scene) -> _Static:
    S = scene.num_slots
    base = np.array([g[0] for g in scene.slot_geoms], np.int32).reshape(S)
    is_cont = np.array(
        [t in ("open_container", "basket") for t in scene.slot_templates], bool
    ).reshape(S)
    handle = np.array(
        [
            -1 if c else g[templates.HANDLE_GEOM]
            for c, g in zip(is_cont, scene.slot_geoms, strict=True)
        ],
        np.int32,
    ).reshape(S)
    R = sc_compile.MAX_REGIONS
    entry = np.zeros((R, 3), np.float32)
    gate = -np.ones(R, np.int32)
    clear = np.full(R, np.nan, np.float32)
    for i, r in enumerate(scene.fixed_regions):
        if r.entry is not None:
            entry[i] = r.entry
        if r.gate is not None:
            gate[i] = scene.art_names.index(r.gate)
        if r.clearance is not None:
            clear[i] = r.clearance
    arts = scene.articulations
    na = max(len(arts), 1)

    def col(f, dim):
        out = np.zeros((na, dim) if dim else na, np.float32)
        for i, a in enumerate(arts):
            out[i] = f(a)
        return out

    return _Static(
        base_geom=base,
        handle_geom=handle,
        is_container=is_cont,
        region_entry=entry,
        region_gate=gate,
        region_clear=clear,
        entry_regions=tuple(i for i, r in enumerate(scene.fixed_regions) if r.entry is not None),
        art_kind=np.array([templates.ART_KINDS.index(a.kind) for a in arts] or [0], np.int32),
        art_handle=col(lambda a: a.handle, 3),
        art_normal=col(lambda a: a.normal, 3),
        art_lateral=col(lambda a: a.lateral, 3),
        art_depth=col(lambda a: a.depth, 0),
        art_gap=col(lambda a: a.gap, 0),
        art_clear=col(lambda a: a.clearance, 0),
        overhangs=tuple((i, a.footprint) for i, a in enumerate(arts) if a.footprint is not None),
        fixture_boxes=_fixture_boxes(scene),
    )


def _fixture_boxes(scene: sc_compile.Scene) -> np.ndarray:
    m = scene.mj_model
    own = set(np.concatenate([np.ravel(g) for g in scene.slot_geoms] + [scene.finger_geoms]))
    ids = [
        g
        for g in range(m.ngeom)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        and m.geom_conaffinity[g] & gripper.BIT_FINGER
        and g not in own
    ]
    return np.asarray(ids, np.int32)


# ----------------------------------------------------------------------------------- helpers


def _wrap_half_turn(a):
    """Wraps an angle difference to [-pi/2, pi/2) (a parallel jaw is symmetric under pi)."""
    return (a + jnp.pi / 2) % jnp.pi - jnp.pi / 2


def _wrap_turn(a):
    """Wraps an angle to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def _yaw_of(mat):
    return jnp.arctan2(mat[1, 0], mat[0, 0])


def _rot2(a, v):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]])


YAW_LIMIT = gripper.WORKSPACE[3][1] - 0.05


def _in_range(yaw, dyaw, period):
    """The yaw change to the target `yaw + dyaw` (modulo `period`: pi for a symmetric grasp, 2 pi for
    an oriented one) that keeps the gripper inside its range, clipped at the range's end if no
    equivalent fits; stable from step to step: the equivalents are ranked by how much they are
    clipped, then by how near they are to the current yaw."""
    target = yaw + dyaw
    k = jnp.arange(-2, 3)
    cands = _wrap_turn(target) + k * period
    clipped = jnp.clip(cands, -YAW_LIMIT, YAW_LIMIT)
    cost = jnp.abs(clipped - cands) + 1e-3 * jnp.abs(clipped - yaw)
    return clipped[jnp.argmin(cost)] - yaw


def _act(ee, target, dyaw, grip, speed=1.0):
    """f32[7] action moving the grip point towards `target` and the yaw by `dyaw` (radians)."""
    d = jnp.clip((target - ee) / gripper.POS_SCALE, -speed, speed)
    dy = jnp.clip(dyaw / gripper.ROT_SCALE, -1.0, 1.0)
    return jnp.concatenate([d, jnp.zeros(2), dy[None], jnp.asarray(grip, jnp.float32)[None]])


def _approach(ee, yaw, target, target_yaw, safe_z, tol, grip, period=jnp.pi):
    """Go to `target` from above: rise to `safe_z` when far, move over it, then descend.

    Returns (action, at_target) where at_target = within Z_TOL of the target, aligned in xy/yaw.
    `target_yaw` is absolute; the yaw error is taken modulo `period` (pi: symmetric jaw).
    """
    xy_err = jnp.linalg.norm(ee[:2] - target[:2])
    dyaw = _in_range(yaw, _wrap_turn(target_yaw - yaw), period)
    aligned = (xy_err < tol) & (jnp.abs(dyaw) < YAW_TOL)
    above = jnp.concatenate([target[:2], jnp.maximum(safe_z, target[2])[None]])
    low = ee[2] < above[2] - 0.02
    # once below the hover height, it keeps going for the target within NEAR_FACTOR x the
    # tolerances (correcting xy / yaw as it goes) rather than rising to realign: with DART noise
    # (~5 mm a step) the strict gate alone flickers a demo between descending and rising at every
    # fine grasp, and a policy trained on it learns the flicker (docs/USAGE.md, the in-domain gap)
    near = low & (xy_err < NEAR_FACTOR * tol) & (jnp.abs(dyaw) < NEAR_FACTOR * YAW_TOL)
    go_on = aligned | near
    rise = jnp.concatenate([ee[:2], above[2:3]])
    goal = jnp.where(go_on[None], target, jnp.where((low & (xy_err > 0.02))[None], rise, above))
    at = go_on & (jnp.abs(ee[2] - target[2]) < Z_TOL)
    return _act(ee, goal, dyaw, grip), at


def _closing(ee, target, tol, opening, opened):
    """Whether fingers that have begun closing at the grasp point should go on closing: they are
    between fully closed (a miss) and `opened`, and the grip point is still within the wider
    CLOSING_FACTOR x tolerances of the target (noise may push it out of the gate that started it)."""
    near = (jnp.linalg.norm(ee[:2] - target[:2]) < CLOSING_FACTOR * tol) & (
        jnp.abs(ee[2] - target[2]) < CLOSING_FACTOR * Z_TOL
    )
    return near & (opening < opened) & (opening > MISSED_OPENING)


# ----------------------------------------------------------------------------------- objects


def _top_near(env: Env, state: State, xy, radius, exclude=-1):
    """Highest top (z) of the present objects whose centre is within `radius` of `xy` plus their
    half footprint (0 if none); `exclude` is a slot to leave out."""
    sc = env.scene
    task = state.task
    pos = state.data.xpos[jnp.asarray(sc.slot_body)]
    reach = radius + jnp.max(task.size[:, :2], axis=1) / 2
    near = (
        task.present
        & (jnp.linalg.norm(pos[:, :2] - xy, axis=1) < reach)
        & (jnp.arange(sc.num_slots) != exclude)
    )
    return jnp.max(jnp.where(near, pos[:, 2] + task.size[:, 2] / 2, 0.0))


def _top_along(env: Env, state: State, a_xy, b_xy, radius, exclude):
    """Highest top of the present objects (but `exclude`) near the segment a_xy -> b_xy: what a
    carried object must clear on its way."""
    sc = env.scene
    task = state.task
    pos = state.data.xpos[jnp.asarray(sc.slot_body)]
    ab = b_xy - a_xy
    t = jnp.clip((pos[:, :2] - a_xy) @ ab / jnp.maximum(ab @ ab, 1e-9), 0.0, 1.0)
    dist = jnp.linalg.norm(pos[:, :2] - (a_xy + t[:, None] * ab), axis=1)
    reach = radius + jnp.max(task.size[:, :2], axis=1) / 2
    near = task.present & (dist < reach) & (jnp.arange(sc.num_slots) != exclude)
    return jnp.max(jnp.where(near, pos[:, 2] + task.size[:, 2] / 2, 0.0))


def _source_clear(env: Env, state: State, st: _Static, p):
    """Height (world z) of the walls around a fixture region (a drawer, a caddy compartment, the
    rack's cradle) that point p is in: what a subject picked there must clear before moving."""
    task = state.task
    d = state.data
    top = jnp.float32(0.0)
    for i in range(len(env.scene.fixed_regions)):
        rb = task.region_body[i]
        rmat = d.xmat[rb]
        half = task.region_half[i]
        loc = rmat.T @ (p - (d.xpos[rb] + rmat @ task.region_center[i]))
        inside = jnp.all(jnp.abs(loc[:2]) <= half[:2]) & (jnp.abs(loc[2]) <= half[2] + 0.05)
        clear = st.region_clear[i]
        wall = (
            d.xpos[rb, 2] + clear
            if not np.isnan(clear)
            else (d.xpos[rb] + rmat @ task.region_center[i])[2] + half[2]
        )
        entry = np.linalg.norm(st.region_entry[i]) > 0.5
        top = jnp.where(inside & (not entry), jnp.maximum(top, wall), top)
    return top


def _clear_z(env: Env, state: State):
    """Grip height at which the fingers clear every object around the gripper (move up first)."""
    ee = state.data.qpos[env.scene.gripper_qpos][:3]
    return _top_near(env, state, ee[:2], 0.05) + gripper.FINGER_TIP_BELOW_GRIP + 0.015


def _slot_pose(env: Env, state: State, s):
    sc = env.scene
    d = state.data
    body = jnp.asarray(sc.slot_body)[s]
    return d.xpos[body], d.xmat[body]


def _grasp_pose(env: Env, state: State, st: _Static, s):
    """Grasp point (world), gripper yaw, whether the grasp is a fine one, and the subject's top."""
    task = state.task
    p, mat = _slot_pose(env, state, s)
    yaw_s = _yaw_of(mat)
    size = task.size[s]
    top = p[2] + size[2] / 2
    z_min = gripper.FINGER_TIP_BELOW_GRIP + 0.004
    is_container = jnp.asarray(st.is_container)[s]
    hg = jnp.asarray(st.handle_geom)[s]
    h_half = task.geom_size[jnp.clip(hg, 0)]
    h_pos = task.geom_pos[jnp.clip(hg, 0)]
    has_handle = (hg >= 0) & (h_half[0] > 2e-3)
    # open container: its near wall (body -x), fingers closing across the wall
    t = jnp.minimum(0.008, 0.1 * jnp.minimum(size[0], size[1]))
    wall = p + mat @ jnp.stack([-(size[0] / 2 - t / 2), 0.0, 0.0])
    # handle: a point 2 cm out along it from its root, fingers closing across it
    along_x = jnp.abs(h_pos[0]) >= jnp.abs(h_pos[1])
    u = jnp.where(
        along_x,
        jnp.stack([jnp.sign(h_pos[0]), 0.0, 0.0]),
        jnp.stack([0.0, jnp.sign(h_pos[1]), 0.0]),
    )
    h_len = 2 * jnp.where(along_x, h_half[0], h_half[1])
    root = h_pos - u * h_len / 2
    hp = p + mat @ (root + u * jnp.minimum(0.02, h_len / 2))
    hp = hp.at[2].set(p[2] + h_pos[2])
    yaw_h = jnp.where(along_x, yaw_s + jnp.pi / 2, yaw_s)
    # solid: across its narrow side, 2.5 cm below the top, shifted / turned a little where a finger
    # would come down on a neighbour
    narrow_x = size[0] <= size[1]
    z_solid = jnp.maximum(top - jnp.minimum(0.025, 0.5 * size[2]), z_min)
    yaw_solid = jnp.where(narrow_x, yaw_s, yaw_s + jnp.pi / 2)
    xy_solid, yaw_solid = _clear_grasp(env, state, s, p[:2], yaw_solid, narrow_x, z_solid)
    xy = jnp.where(is_container, wall[:2], jnp.where(has_handle, hp[:2], xy_solid))
    z = jnp.where(is_container, top - 0.012, jnp.where(has_handle, hp[2], z_solid))
    yaw = jnp.where(is_container, yaw_s, jnp.where(has_handle, yaw_h, yaw_solid))
    g = jnp.concatenate([xy, jnp.maximum(z, z_min)[None]])
    return g, yaw, has_handle, top


def _rect_gap(c1, a1, h1, c2, a2, h2):
    """Separating-axis gap between two rectangles in the plane (centre f32[2], axes f32[2, 2] as
    rows, half extents f32[2]): > 0 iff they are apart, and never more than their distance."""
    axes = jnp.concatenate([a1, a2])
    proj1 = jnp.abs(axes @ a1.T) @ h1
    proj2 = jnp.abs(axes @ a2.T) @ h2
    return jnp.max(jnp.abs(axes @ (c2 - c1)) - proj1 - proj2)


def _plane_axes(mats):
    """f32[N, 2, 2] rows: the x and y axes in the plane of N box frames (f32[N, 3, 3])."""
    ax = jnp.swapaxes(mats[:, :2, :2], 1, 2)
    return ax / jnp.maximum(jnp.linalg.norm(ax, axis=2, keepdims=True), 1e-6)


def _rect_gaps(c, axes, half, centres, box_axes, box_half):
    """f32[N] `_rect_gap` of one rectangle to N footprints (centres f32[N, 2], axes as rows)."""
    return jax.vmap(lambda cc, a2, h: _rect_gap(c, axes, half, cc, a2, h))(
        centres, box_axes, box_half
    )


def _clear_grasp(env: Env, state: State, s, xy, yaw, narrow_x, z):
    """(xy, yaw) of a solid's grasp, moved along its long side or turned a little so that the open
    fingers come down clear of the neighbours (a carton lying next to the tomato sauce).

    Candidates: offsets along the subject's long side that keep both fingers on it, and turns of
    GRASP_TILT that still leave the object narrower than the open jaw. The nearest candidate whose
    fingers clear every neighbour (taller than the fingertips at the grasp) by GRASP_CLEAR is taken;
    the plain grasp when it does. Objects under or around the subject (a basket it sits in) are no
    obstacles. Neighbours rest still while the gripper approaches, so the choice is stable."""
    task = state.task
    pos = state.data.xpos[jnp.asarray(env.scene.slot_body)]
    mats = state.data.xmat[jnp.asarray(env.scene.slot_body)]
    size = task.size[s]
    w_close = jnp.where(narrow_x, size[0], size[1])
    l_along = jnp.where(narrow_x, size[1], size[0])
    yaw_s = jnp.arctan2(mats[s, 1, 0], mats[s, 0, 0])
    along = jnp.where(narrow_x, yaw_s + jnp.pi / 2, yaw_s)
    along = jnp.stack([jnp.cos(along), jnp.sin(along)])
    reach = jnp.maximum(l_along / 2 - FINGER_BLOCK_HALF - 0.003, 0.0)
    offs = jnp.arange(-3, 4) / 3 * reach  # an exact 0 in the middle
    tilts = jnp.array([0.0, -GRASP_TILT, GRASP_TILT])
    tilt_ok = (tilts == 0) | (
        w_close * jnp.cos(tilts) + l_along * jnp.sin(jnp.abs(tilts))
        <= 2 * gripper.FINGER_OPEN - 0.012
    )
    ax = _plane_axes(mats)  # neighbours' footprints
    half = task.size[:, :2] / 2
    loc = jnp.einsum("sij,sj->si", ax, xy - pos[:, :2])
    around = jnp.all(jnp.abs(loc) < half, axis=1)  # the subject stands on / in it
    tall = pos[:, 2] + task.size[:, 2] / 2 > z - gripper.FINGER_TIP_BELOW_GRIP
    obstacle = task.present & tall & ~around & (jnp.arange(env.scene.num_slots) != s)
    fx = gripper.FINGER_HALF[0]
    f_half = jnp.array(gripper.FINGER_HALF[:2])

    def clearance(o, t):
        g = xy + o * along
        a = yaw + t
        u = jnp.stack([jnp.cos(a), jnp.sin(a)])
        v = jnp.stack([-u[1], u[0]])
        f_ax = jnp.stack([u, v])
        fingers = g + jnp.array([-1.0, 1.0])[:, None] * (gripper.FINGER_OPEN + fx) * u
        gaps = jax.vmap(lambda fc: _rect_gaps(fc, f_ax, f_half, pos[:, :2], ax, half))(fingers)
        return jnp.min(jnp.where(obstacle[None], gaps, jnp.inf))

    o_grid, t_grid = jnp.meshgrid(offs, tilts)
    cl = jax.vmap(jax.vmap(clearance))(o_grid, t_grid)
    score = (
        jnp.minimum(cl, GRASP_CLEAR)
        - 0.05 * jnp.abs(o_grid)
        - 0.01 * jnp.abs(t_grid)
        - jnp.where(tilt_ok[:, None], 0.0, 1.0)
    )
    best = jnp.argmax(score)
    return xy + o_grid.ravel()[best] * along, yaw + t_grid.ravel()[best]


def _block_gap(env: Env, state: State, st: _Static, c, yaw, z_lo, z_hi, exclude):
    """Gap (m) between the closed fingers' footprint at grip xy `c` and yaw, spanning world z
    [z_lo, z_hi], and every fixture box or present object (but slot `exclude`) that reaches into
    that z range: > 0 where the fingers fit there (inf if nothing is in range)."""
    task = state.task
    d = state.data
    u = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
    f_ax = jnp.stack([u, jnp.stack([-u[1], u[0]])])
    f_half = jnp.array([2 * gripper.FINGER_HALF[0], gripper.FINGER_HALF[1]])

    def gaps(centre, mat, half, z_half, keep):
        g = _rect_gaps(c, f_ax, f_half, centre[:, :2], _plane_axes(mat), half[:, :2])
        in_z = (centre[:, 2] + z_half > z_lo) & (centre[:, 2] - z_half < z_hi)
        return jnp.min(jnp.where(keep & in_z, g, jnp.inf), initial=jnp.inf)

    body = jnp.asarray(env.scene.slot_body)
    objects = gaps(
        d.xpos[body],
        d.xmat[body],
        task.size / 2,
        task.size[:, 2] / 2,
        task.present & (jnp.arange(env.scene.num_slots) != exclude),
    )
    if not len(st.fixture_boxes):
        return objects
    gb = jnp.asarray(st.fixture_boxes)
    mat, half = d.geom_xmat[gb], task.geom_size[gb]
    z_half = jnp.einsum("gk,gk->g", jnp.abs(mat[:, 2, :]), half)
    return jnp.minimum(objects, gaps(d.geom_xpos[gb], mat, half, z_half, jnp.ones(len(gb), bool)))


def _footprint(task, st: _Static, s):
    """Full extents (x, y) of the subject's body box (its handle excluded)."""
    return 2 * task.geom_size[jnp.asarray(st.base_geom)[s], :2]


def _overflow(fp, theta, half):
    """How far a footprint (x, y) turned by theta sticks out of a region (negative: it fits)."""
    c, s = jnp.abs(jnp.cos(theta)), jnp.abs(jnp.sin(theta))
    ex = c * fp[0] + s * fp[1]
    ey = s * fp[0] + c * fp[1]
    return jnp.maximum(ex - (2 * half[0] - FIT_MARGIN), ey - (2 * half[1] - FIT_MARGIN))


def _fits(fp, theta, half):
    return _overflow(fp, theta, half) <= 0.0


def _destination(env: Env, state: State, st: _Static, k, row):
    """Where predicate k puts its subject.

    Returns a dict: xy (world, this subject's spot), surface (z the bottom goes to), rim (z to clear
    while carrying), dpsi (the subject's remaining yaw rotation), entry (bool: side opening),
    out (f32[3] outward opening direction), half (region half extents), center (world).
    """
    task = state.task
    d = state.data
    P = task.pred_op.shape[1]
    t_slot = task.pred_target_slot[row, k]
    t_reg = task.pred_target_region[row, k]
    s = jnp.clip(task.pred_subj[row, k], 0)
    ts = jnp.clip(t_slot, 0)
    body_t = jnp.asarray(env.scene.slot_body)[ts]
    slot_xy = d.xpos[body_t, :2]
    slot_top = d.xpos[body_t, 2] + task.size[ts, 2] / 2
    tr = jnp.clip(t_reg, 0)
    rb = task.region_body[tr]
    rmat = d.xmat[rb]
    half = task.region_half[tr]
    c = d.xpos[rb] + rmat @ task.region_center[tr]
    is_in = task.pred_op[row, k] == OP_IN
    surface_r = jnp.where(is_in, c[2] - half[2], c[2])
    clear = jnp.asarray(st.region_clear)[tr]
    rim_r = jnp.where(
        jnp.isnan(clear),
        jnp.where(is_in, c[2] + half[2], c[2]),
        d.xpos[rb, 2] + jnp.nan_to_num(clear),
    )
    entry_l = jnp.asarray(st.region_entry)[tr]
    entry = (t_slot < 0) & (jnp.linalg.norm(entry_l) > 0.5)
    out = rmat @ entry_l

    # several subjects for one region: spots along its shorter horizontal axis
    ops = task.pred_op[row]
    same = (
        (t_slot < 0) & ((ops == OP_ON) | (ops == OP_IN)) & (task.pred_target_region[row] == t_reg)
    )
    n = jnp.sum(same)
    idx = jnp.sum(same & (jnp.arange(P) < k))
    subj_all = jnp.clip(task.pred_subj[row], 0)
    fps = jax.vmap(lambda j: _footprint(task, st, j))(subj_all)  # [P, 2]
    spacing = jnp.max(jnp.where(same, jnp.min(fps, axis=1), 0.0)) + SPOT_GAP
    axis_x = half[0] <= half[1]
    off = (idx - (n - 1) / 2) * spacing
    off_local = jnp.where(axis_x, jnp.stack([off, 0.0, 0.0]), jnp.stack([0.0, off, 0.0]))
    spot = c + rmat @ off_local
    # into a drawer: against its front wall, clear of the drawer handles above its back part
    gate = jnp.asarray(st.region_gate)[tr]
    fwd = jnp.where((gate >= 0) & ~entry, 1.0, 0.0)
    g_body = jnp.asarray(env.scene.art_body)[jnp.clip(gate, 0)] if len(env.scene.art_names) else rb
    g_out = d.xmat[g_body] @ jnp.asarray(st.art_normal)[jnp.clip(gate, 0)]
    half_out = jnp.abs(rmat.T @ g_out) @ half
    spot = spot + fwd * g_out * jnp.maximum(
        half_out - jnp.max(_footprint(task, st, s)) / 2 - 0.008, 0.0
    )
    # too tall to be `in` the region standing: its centre would stay above the region's box (a wine
    # bottle in a drawer, which could not close over it either). Stand it at the near end of the
    # region's long horizontal axis, to be pushed over along that axis (`_tip`): lying, its centre
    # lands near the middle.
    h_s = task.size[s, 2]
    lay = is_in & (t_slot < 0) & ~entry & (surface_r + h_s / 2 > c[2] + half[2] + 1e-3)
    long_x = half[0] >= half[1]
    ax = rmat @ jnp.where(long_x, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    ax = ax.at[2].set(0.0)
    ax = ax / jnp.maximum(jnp.linalg.norm(ax), 1e-6)
    ax = jnp.where(ax[0] < 0, -ax, ax)  # pushed away from the robot (it stands at -x)
    half_long = jnp.where(long_x, half[0], half[1])
    stand = half_long - jnp.max(_footprint(task, st, s)) / 2 - 0.004
    spot = jnp.where(lay, spot + ax * ((c - spot) @ ax - jnp.maximum(stand, 0.0)), spot)

    # orientation: fit narrow fixture / basket regions; several subjects: short axis along the spots
    _, smat = _slot_pose(env, state, s)
    yaw_s = _yaw_of(smat)
    yaw_r = _yaw_of(rmat)
    rel = yaw_s - yaw_r
    fp = _footprint(task, st, s)
    short_x = fp[0] <= fp[1]
    theta_multi = jnp.where(axis_x == short_x, 0.0, jnp.pi / 2)
    # keep the yaw if it fits, else the region-aligned yaw that sticks out least (a region's box can
    # be a little smaller than the space inside the walls)
    aligned = jnp.where(
        _overflow(fp, 0.0, half) <= _overflow(fp, jnp.pi / 2, half), 0.0, jnp.pi / 2
    )
    theta_single = jnp.where(_fits(fp, rel, half), rel, aligned)
    theta = jnp.where(n > 1, theta_multi, theta_single)
    control = (t_slot < 0) & (rb != 0)
    dpsi = jnp.where(control, _wrap_half_turn(theta - rel), 0.0)
    # side opening: a handle points out of it (the fingers come out first)
    hg = jnp.asarray(st.handle_geom)[s]
    h_pos = task.geom_pos[jnp.clip(hg, 0)]
    has_handle = (hg >= 0) & (task.geom_size[jnp.clip(hg, 0), 0] > 2e-3)
    h_yaw = yaw_s + jnp.arctan2(h_pos[1], h_pos[0])
    dpsi_entry = jnp.where(has_handle, _wrap_turn(jnp.arctan2(out[1], out[0]) - h_yaw), dpsi)
    dpsi = jnp.where(entry, dpsi_entry, dpsi)
    # ... and its grasp is chosen (of the jaw's two) so that the gripper can then turn it there
    along_x = jnp.abs(h_pos[0]) >= jnp.abs(h_pos[1])
    off0 = jnp.where(along_x, jnp.pi / 2, 0.0)  # gripper yaw minus subject yaw for a handle grasp
    final = jnp.arctan2(out[1], out[0]) - jnp.arctan2(h_pos[1], h_pos[0])  # subject yaw when placed
    off = jnp.where(
        jnp.abs(_wrap_turn(final + off0)) <= jnp.abs(_wrap_turn(final + off0 + jnp.pi)),
        off0,
        off0 + jnp.pi,
    )
    oriented = entry & has_handle

    xy = jnp.where(t_slot >= 0, slot_xy, spot[:2])
    surface = jnp.where(t_slot >= 0, slot_top, surface_r)
    rim = jnp.where(t_slot >= 0, slot_top, rim_r)
    return dict(
        xy=xy,
        surface=surface,
        rim=rim,
        dpsi=dpsi,
        entry=entry,
        out=out,
        half=half,
        center=c,
        rmat=rmat,
        oriented=oriented,
        grasp_yaw=yaw_s + off,
        in_slot=(t_slot < 0) & is_in & jnp.any(jnp.asarray(env.scene.slot_body) == rb),
        lay=lay,
        tip_dir=ax,
    )


def _pick(env: Env, state: State, st: _Static, s, dst):
    """Action approaching / grasping slot s (not yet grasped) for destination `dst`."""
    qg = state.data.qpos[env.scene.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    g, g_yaw, fine, top_s = _grasp_pose(env, state, st, s)
    # an oriented placement fixes which of the jaw's two grasps to take: target that yaw exactly
    g_yaw = jnp.where(
        dst["oriented"], yaw + _in_range(yaw, _wrap_turn(dst["grasp_yaw"] - yaw), 2 * jnp.pi), g_yaw
    )
    opening = gripper.opening(qg)
    tol = jnp.where(fine, XY_TOL_FINE, XY_TOL)
    safe = jnp.maximum(jnp.maximum(g[2] + HOVER, top_s + 0.03), _clear_z(env, state))
    period = jnp.where(dst["oriented"], 2 * jnp.pi, jnp.pi)
    a_go, at_grasp = _approach(ee, yaw, g, g_yaw, safe, tol, OPEN_CMD, period)
    # fingers closed on nothing away from the grasp pose: open them where we are
    a_open = _act(ee, ee + jnp.array([0.0, 0.0, 0.02]), 0.0, OPEN_CMD)
    a_close = _act(ee, g, _in_range(yaw, _wrap_turn(g_yaw - yaw), period), CLOSE_CMD)
    closing = _closing(ee, g, tol, opening, 0.85)
    return jnp.where(at_grasp | closing, a_close, jnp.where(opening < 0.85, a_open, a_go))


def _carry(env: Env, state: State, st: _Static, k, row):
    """Action carrying the grasped subject of predicate k to its destination and releasing it."""
    task = state.task
    qg = state.data.qpos[env.scene.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    s = jnp.clip(task.pred_subj[row, k], 0)
    p_s, _ = _slot_pose(env, state, s)
    dst = _destination(env, state, st, k, row)
    h = task.size[s, 2]
    bottom = p_s[2] - h / 2
    dpsi = _in_range(yaw, dst["dpsi"], jnp.where(dst["entry"], 2 * jnp.pi, jnp.pi))
    grip_off = ee - p_s  # the grasp offset, rotated with the subject
    off_xy = _rot2(dpsi, grip_off[:2])
    yaw_ok = jnp.abs(dpsi) < 0.06

    # ---- from above
    reach = jnp.max(task.size[s, :2]) / 2
    others = _top_along(env, state, p_s[:2], dst["xy"], reach + 0.02, s)
    others = jnp.maximum(others, _source_clear(env, state, st, p_s))
    travel = jnp.maximum(jnp.maximum(dst["rim"], dst["surface"]), others) + TRAVEL_CLEARANCE
    goal_xy = dst["xy"] + off_xy
    far = (jnp.linalg.norm(ee[:2] - goal_xy) > XY_TOL) | ~yaw_ok
    lifted = bottom > travel - 0.02
    need_lift = far & ~lifted
    lift = jnp.concatenate([ee[:2], (ee[2] + travel - bottom + 0.005)[None]])
    # carried level (from a drawer or a cabinet's top, not down into what is in between)
    carry = jnp.concatenate([goal_xy, (ee[2] + jnp.maximum(travel - bottom, 0.0))[None]])
    lower = jnp.concatenate([goal_xy, (ee[2] - (bottom - dst["surface"]) + 0.004)[None]])
    target = jnp.where(need_lift[None], lift, jnp.where(far[None], carry, lower))
    # into a basket, let go once the fingers reach its rim (they hold the subject outside it)
    at_rim = dst["in_slot"] & (ee[2] - gripper.FINGER_TIP_BELOW_GRIP < dst["rim"] + 0.01)
    release = ~far & ((bottom - dst["surface"] < RELEASE_GAP) | at_rim)
    dyaw = jnp.where(lifted, dpsi, 0.0)
    a_top = _act(ee, target, dyaw, jnp.where(release, OPEN_CMD, CLOSE_CMD), CARRY_SPEED)
    # lifting from under an open drawer: slide out along its opening direction first
    fp = _footprint(task, st, s)
    r = jnp.linalg.norm(fp) / 2
    for a, (x0, y0, x1, y1, z0) in st.overhangs:
        body = jnp.asarray(env.scene.art_body)[a]
        dmat = state.data.xmat[body]
        loc = dmat.T @ (p_s - state.data.xpos[body])
        under = (
            (loc[0] > x0 - r)
            & (loc[0] < x1 + r)
            & (loc[1] > y0 - r)
            & (loc[1] < y1 + r)
            & (p_s[2] + h / 2 < z0 + 0.01)
        )
        slide = dmat @ jnp.stack([0.0, y0 - r - 0.02 - loc[1], 0.0])
        a_out = _act(ee, ee + slide.at[2].set(0.005), 0.0, CLOSE_CMD, CARRY_SPEED)
        a_top = jnp.where(need_lift & under, a_out, a_top)

    # ---- through a side opening (outward direction `out`)
    out = dst["out"]
    lat = jnp.stack([-out[1], out[0], 0.0])
    c = dst["center"]
    floor = dst["surface"]
    rel = p_s - c
    d_out = rel @ out
    d_lat = rel @ lat
    half_out = jnp.abs(dst["rmat"].T @ out) @ dst["half"]
    # how far the subject (handle included) reaches from its centre
    reach = jnp.max(task.geom_size[jnp.asarray(st.base_geom)[s], :2]) + 2 * jnp.max(
        task.geom_size[jnp.clip(jnp.asarray(st.handle_geom)[s], 0), :2]
    )
    staging = half_out + 0.04 + reach
    entry_bottom = floor + 0.012
    stage_c = c[:2] + out[:2] * staging
    e_travel = (
        jnp.maximum(entry_bottom, _top_along(env, state, p_s[:2], stage_c, reach + 0.02, s)) + 0.05
    )
    at_lat = jnp.abs(d_lat) < 0.008
    low_enough = bottom < entry_bottom + 0.015
    corridor = at_lat & yaw_ok & low_enough & (d_out < staging + 0.01)
    inside = corridor & (jnp.abs(d_out) < 0.008)
    at_staging = at_lat & yaw_ok & (jnp.abs(d_out - staging) < 0.008)
    e_lifted = bottom > e_travel - 0.02
    stage_xy = stage_c + off_xy
    e_dyaw = jnp.where(e_lifted, dpsi, 0.0)
    t_in = jnp.concatenate([c[:2] + grip_off[:2], ee[2:3]])
    t_down = jnp.concatenate([stage_xy, (ee[2] - (bottom - entry_bottom))[None]])
    t_lower = jnp.concatenate([t_in[:2], (ee[2] - (bottom - floor) + 0.004)[None]])
    t_go = jnp.concatenate([stage_xy, (ee[2] + e_travel - bottom)[None]])
    t_lift = jnp.concatenate([ee[:2], (ee[2] + e_travel - bottom + 0.005)[None]])
    stage_far = jnp.linalg.norm(ee[:2] - stage_xy) > XY_TOL
    e_target = jnp.where(
        inside[None],
        t_lower,
        jnp.where(
            corridor[None],
            t_in,
            jnp.where(
                at_staging[None], t_down, jnp.where((stage_far & ~e_lifted)[None], t_lift, t_go)
            ),
        ),
    )
    e_release = inside & (bottom - floor < RELEASE_GAP)
    a_side = _act(
        ee,
        e_target,
        jnp.where(corridor | at_staging, 0.0, e_dyaw),
        jnp.where(e_release, OPEN_CMD, CLOSE_CMD),
        0.6,
    )
    return jnp.where(dst["entry"], a_side, a_top)


def _push(env: Env, state: State, st: _Static, k, row):
    """Action pushing the subject of predicate k (a plate) along the table to its destination."""
    task = state.task
    qg = state.data.qpos[env.scene.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    s = jnp.clip(task.pred_subj[row, k], 0)
    p, mat = _slot_pose(env, state, s)
    dst = _destination(env, state, st, k, row)
    dvec = dst["xy"] - p[:2]
    to_dst = dvec / jnp.maximum(jnp.linalg.norm(dvec), 1e-6)
    bh = task.geom_size[jnp.asarray(st.base_geom)[s]]
    push_z = jnp.maximum(p[2] + 0.004, 0.012)
    z_lo = push_z - gripper.FINGER_TIP_BELOW_GRIP
    z_hi = z_lo + 2 * gripper.FINGER_HALF[2]

    def plan(phi):
        """(direction, subject's half extent along it, yaw, room behind) for a push turned phi
        off the line to the destination."""
        dirn = jnp.where(phi == 0, to_dst, _rot2(phi, to_dst))
        half_along = jnp.abs(dirn @ mat[:2, 0]) * bh[0] + jnp.abs(dirn @ mat[:2, 1]) * bh[1]
        pre = p[:2] - dirn * (half_along + FINGER_BLOCK_HALF + 0.015)
        yaw_p = jnp.arctan2(dirn[1], dirn[0]) + jnp.pi / 2  # closed fingers' narrow side leads
        return dirn, half_along, yaw_p, _block_gap(env, state, st, pre, yaw_p, z_lo, z_hi, s)

    # where the fingers cannot come down behind the subject (a drawer handle there), push it off
    # the straight line for a while, from the nearest turn that has room
    phis = jnp.array([0.0, PUSH_TURN, -PUSH_TURN, 2 * PUSH_TURN, -2 * PUSH_TURN])
    dirns, halves, yaws, gaps = jax.vmap(plan)(phis)
    best = jnp.argmax((gaps > PUSH_ROOM) - 0.01 * jnp.abs(phis))
    dirn, half_along, push_yaw = dirns[best], halves[best], yaws[best]
    perp = jnp.stack([-dirn[1], dirn[0]])
    back = half_along + FINGER_BLOCK_HALF + 0.015
    pre = jnp.concatenate([p[:2] - dirn * back, push_z[None]])
    rel = ee[:2] - p[:2]
    along, side = rel @ dirn, rel @ perp
    behind = (
        (along < -half_along)
        & (along > -(back + 0.03))
        & (jnp.abs(side) < 0.02)
        & (jnp.abs(ee[2] - push_z) < 0.012)
    )
    pushing = jnp.concatenate([ee[:2] + dirn * 0.015 - perp * side, push_z[None]])
    a_push = _act(
        ee, pushing, _in_range(yaw, _wrap_half_turn(push_yaw - yaw), jnp.pi), CLOSE_CMD, 0.3
    )
    a_go, _ = _approach(
        ee,
        yaw,
        pre,
        push_yaw,
        jnp.maximum(p[2] + 0.06, _clear_z(env, state)),
        XY_TOL_FINE,
        CLOSE_CMD,
    )
    return jnp.where(behind, a_push, a_go)


def _tip(env: Env, state: State, st: _Static, k, row, dst):
    """(tipping, action): whether the subject of predicate k stands, let go, where its destination
    has it pushed over (`dst["lay"]`), and the action pushing its top along `dst["tip_dir"]` with
    the closed fingers (their closing axis along the push: one finger leads, so the push never
    reads as a grasp)."""
    task = state.task
    qg = state.data.qpos[env.scene.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    s = jnp.clip(task.pred_subj[row, k], 0)
    p, mat = _slot_pose(env, state, s)
    h = task.size[s, 2]
    dirn = dst["tip_dir"][:2]
    perp = jnp.stack([-dirn[1], dirn[0]])
    bh = task.geom_size[jnp.asarray(st.base_geom)[s]]
    a = jnp.abs(dirn @ mat[:2, 0]) * bh[0] + jnp.abs(dirn @ mat[:2, 1]) * bh[1]
    bottom = p - mat[:, 2] * h / 2
    top = p + mat[:, 2] * h / 2
    standing = jnp.abs(mat[2, 2]) > 0.5
    at_spot = (jnp.linalg.norm(bottom[:2] - dst["xy"]) < 0.025) & (
        bottom[2] < dst["surface"] + 0.02
    )
    push_z = dst["surface"] + h - 0.025
    lead = 2 * gripper.FINGER_HALF[0]  # closed fingers: the leading one's face from the grip point
    pre = jnp.concatenate([top[:2] - dirn * (a + lead + 0.015), push_z[None]])
    push_yaw = jnp.arctan2(dirn[1], dirn[0])
    rel = ee[:2] - top[:2]
    along, side = rel @ dirn, rel @ perp
    behind = (
        (along < -a + 0.005)
        & (along > -(a + lead + 0.04))
        & (jnp.abs(side) < 0.02)
        & (jnp.abs(ee[2] - push_z) < 0.015)
    )
    dyaw = _in_range(yaw, _wrap_half_turn(push_yaw - yaw), jnp.pi)
    pushing = jnp.concatenate([ee[:2] + dirn * 0.015 - perp * side, push_z[None]])
    a_push = _act(ee, pushing, dyaw, CLOSE_CMD, 0.3)
    safe = jnp.maximum(top[2] + 0.03, _clear_z(env, state))
    a_go, _ = _approach(ee, yaw, pre, push_yaw, safe, XY_TOL, CLOSE_CMD)
    # fingers still open around the subject (just let go): keep them open until clear of it
    opening = gripper.opening(qg)
    around = (jnp.linalg.norm(ee[:2] - p[:2]) < a + 0.03) & (
        ee[2] - gripper.FINGER_TIP_BELOW_GRIP < top[2] + 0.005
    )
    a_go = a_go.at[6].set(jnp.where((opening > 0.3) & around, OPEN_CMD, CLOSE_CMD))
    t0, t1 = state.touch_now[0, s], state.touch_now[1, s]
    tipping = dst["lay"] & standing & at_spot & ~(t0 & t1)
    return tipping, jnp.where(behind, a_push, a_go)


# ------------------------------------------------------------------------------ articulations


def _articulate(env: Env, state: State, st: _Static, a, want_open, turn_on):
    """Action operating articulation a (traced index): open / close a drawer or door, turn a knob."""
    sc = env.scene
    d = state.data
    qg = d.qpos[sc.gripper_qpos]
    ee, yaw = qg[:3], qg[3]
    body = jnp.asarray(sc.art_body)[a]
    P, R = d.xpos[body], d.xmat[body]
    h = P + R @ jnp.asarray(st.art_handle)[a]
    out = R @ jnp.asarray(st.art_normal)[a]
    lat = R @ jnp.asarray(st.art_lateral)[a]
    depth = jnp.asarray(st.art_depth)[a]
    gap = jnp.asarray(st.art_gap)[a]
    safe = jnp.maximum(jnp.asarray(st.art_clear)[a], _clear_z(env, state))
    kind = jnp.asarray(st.art_kind)[a]
    # the closing axis along the handle bar: the closed fingers' narrow side faces `out`
    lat_yaw = jnp.arctan2(lat[1], lat[0])
    rel = ee - h
    n, lt, dz = rel @ out, rel @ lat, rel[2]

    # drawer, open: hook the closed fingers into the gap behind the bar, pull outwards
    hook = h - out * (depth + gap / 2)
    hooked = (n < -depth) & (n > -(depth + gap)) & (jnp.abs(lt) < 0.035) & (jnp.abs(dz) < 0.015)
    a_pull = _act(
        ee,
        jnp.concatenate([ee[:2], h[2:3]]) + out * PULL_STEP * 2 - lat * lt,
        _in_range(yaw, _wrap_half_turn(lat_yaw - yaw), jnp.pi),
        CLOSE_CMD,
        0.4,
    )
    a_hook, _ = _approach(ee, yaw, hook, lat_yaw, safe, XY_TOL_FINE, CLOSE_CMD)
    a_slide_open = jnp.where(hooked, a_pull, a_hook)

    # drawer / door, close: push the bar (door: its outer face) inwards from outside
    contact = depth + FINGER_BLOCK_HALF
    pre = h + out * (contact + 0.03)
    on_face = (n > depth) & (n < contact + 0.05) & (jnp.abs(lt) < 0.05) & (jnp.abs(dz) < 0.015)
    a_press = _act(
        ee,
        jnp.concatenate([ee[:2], h[2:3]]) - out * PULL_STEP * 2 - lat * lt,
        _in_range(yaw, _wrap_half_turn(lat_yaw - yaw), jnp.pi),
        CLOSE_CMD,
        0.4,
    )
    a_pre, _ = _approach(ee, yaw, pre, lat_yaw, safe, XY_TOL_FINE, CLOSE_CMD)
    a_close = jnp.where(on_face, a_press, a_pre)

    # knob: grasp the bar (fingers close along `out`), then turn with the gripper's yaw
    knob_yaw = _wrap_half_turn(jnp.arctan2(out[1], out[0]))  # in [-pi/2, pi/2): room to turn 1 rad
    finger = state.touch_now[:, sc.num_slots + a]
    grasped = finger[0] & finger[1]
    dyaw = knob_yaw - yaw
    xy_err = jnp.linalg.norm(ee[:2] - h[:2])
    aligned = (xy_err < XY_TOL_FINE) & (jnp.abs(dyaw) < KNOB_YAW_TOL)
    above = jnp.concatenate([h[:2], jnp.maximum(safe, h[2])[None]])
    low = ee[2] < above[2] - 0.02
    far = xy_err > 0.02
    # as in _approach: once low, go on for the bar within the wider gate rather than rise again
    near = low & (xy_err < NEAR_FACTOR * XY_TOL_FINE) & (jnp.abs(dyaw) < NEAR_FACTOR * KNOB_YAW_TOL)
    goal = jnp.where(
        (aligned | near)[None],
        h,
        jnp.where((low & far)[None], jnp.concatenate([ee[:2], above[2:3]]), above),
    )
    at = (aligned | near) & (jnp.abs(ee[2] - h[2]) < KNOB_Z_TOL)
    opening = gripper.opening(qg)
    closing = _closing(ee, h, XY_TOL_FINE, opening, 0.5 * (1.0 - KNOB_GRIP) - 0.05)
    a_reach = _act(ee, goal, dyaw, KNOB_GRIP)
    a_grab = _act(ee, h, dyaw, CLOSE_CMD)
    a_turn = _act(ee, h, jnp.where(turn_on, KNOB_YAW_STEP, -KNOB_YAW_STEP), CLOSE_CMD)
    a_knob = jnp.where(grasped, a_turn, jnp.where(at | closing, a_grab, a_reach))

    # doors are not opened (no task asks for it; LIBERO's door handle leaves no room to hook)
    a_open = jnp.where(kind == KIND_SLIDE, a_slide_open, a_close)
    a_art = jnp.where(want_open, a_open, a_close)
    return jnp.where(kind == KIND_KNOB, a_knob, a_art)


# --------------------------------------------------------------------------------------- main


def expert_action(env: Env, state: State, row=0) -> jax.Array:
    """f32[7] the expert's action for this state, following goal row `row` (0 faithful, 1 biased).

    Args:
      env: the Env (static).
      state: one trial's State.
      row: traced int; 1 makes the expert execute the biased (training) task instead — used to test
        that the biased metrics fire.
    """
    sc = env.scene
    st = _static(sc)
    task = state.task
    d = state.data
    qg = d.qpos[sc.gripper_qpos]
    ee = qg[:3]
    arts = env.art_state(d)
    na = len(sc.art_names)
    holds = predicates.evaluate_each(task, d.xpos, d.xmat, jnp.asarray(sc.slot_body), arts)[row]
    ops = task.pred_op[row]
    P = ops.shape[0]
    subj = task.pred_subj[row]
    if na:
        a_all = arts[jnp.clip(subj, 0, na - 1)]
        strict = jnp.select(
            [ops == OP_OPEN, ops == OP_CLOSE, ops == OP_TURNON, ops == OP_TURNOFF],
            [a_all > DONE_OPEN, a_all < DONE_CLOSE, a_all > DONE_ON, a_all < DONE_OFF],
            True,
        )
    else:
        strict = jnp.ones(P, bool)
    # an on/in predicate is done once its subject has been let go (not while still carried)
    closed = gripper.opening(qg) < 0.6
    t0, t1 = state.touch_now[0, jnp.clip(subj, 0)], state.touch_now[1, jnp.clip(subj, 0)]
    held = (t0 & t1) | ((t0 | t1) & closed)
    strict = strict & ~(((ops == OP_ON) | (ops == OP_IN)) & held)
    pending = (ops > 0) & ~(holds & strict)
    prio = jnp.arange(P) + P * (ops == OP_CLOSE)
    k = jnp.argmin(jnp.where(pending, prio, 10 * P))
    all_done = ~jnp.any(pending)
    op = ops[k]
    s = jnp.clip(subj[k], 0)
    grasped = held[k]
    retreat = _act(ee, ee + jnp.array([0.0, 0.0, 0.05]), 0.0, OPEN_CMD)

    # objects: pick, carry, place (or push)
    dst = _destination(env, state, st, k, row)
    a_pick = _pick(env, state, st, s, dst)
    a_carry = _carry(env, state, st, k, row)
    hg = jnp.asarray(st.handle_geom)[s]
    fp = _footprint(task, st, s)
    pushable = (
        (jnp.asarray([t == "flat" for t in sc.slot_templates])[s])
        & ~((hg >= 0) & (task.geom_size[jnp.clip(hg, 0), 0] > 2e-3))
        & (jnp.min(fp) > 2 * gripper.FINGER_OPEN - 0.01)
    )
    a_obj = jnp.where(pushable, _push(env, state, st, k, row), jnp.where(grasped, a_carry, a_pick))
    # a subject too tall to stand in its region, put down at its spot there: push it over
    tipping, a_tip = _tip(env, state, st, k, row, dst)
    a_obj = jnp.where(tipping, a_tip, a_obj)
    if not na:
        return jnp.where(all_done, retreat, a_obj).astype(jnp.float32)

    # articulations; an on/in region behind a closed articulation opens it first
    t_reg = task.pred_target_region[row, k]
    gate = jnp.asarray(st.region_gate)[jnp.clip(t_reg, 0)]
    gated = ((op == OP_ON) | (op == OP_IN)) & (t_reg >= 0) & (gate >= 0) & ~grasped
    gate_closed = gated & (arts[jnp.clip(gate, 0)] < GATE_OPEN)
    a_idx = jnp.where(gate_closed, jnp.clip(gate, 0), jnp.clip(subj[k], 0, na - 1))
    want_open = gate_closed | (op == OP_OPEN)
    a_art = _articulate(env, state, st, a_idx, want_open, op == OP_TURNON)
    is_art = gate_closed | ((op >= OP_OPEN) & (op <= OP_TURNOFF))
    a = jnp.where(is_art, a_art, a_obj)

    a = jnp.where(all_done, retreat, a)
    # inside an enclosure (the microwave) and not carrying something in: back out through the front
    for i in st.entry_regions:
        inside, a_exit = _exit(env, state, st, i)
        carrying_in = closed & ~is_art & ~all_done & (t_reg == i)
        a = jnp.where(inside & ~carrying_in, a_exit, a)
    return a.astype(jnp.float32)


def _exit(env: Env, state: State, st: _Static, i: int):
    """(inside, action): whether the grip point is inside the side-opening region i (static) up to
    just past its front, and the action backing out through the opening with open fingers."""
    task = state.task
    d = state.data
    ee = d.qpos[env.scene.gripper_qpos][:3]
    rb = task.region_body[i]
    rmat = d.xmat[rb]
    entry = jnp.asarray(st.region_entry[i])
    half = task.region_half[i]
    loc = rmat.T @ (ee - (d.xpos[rb] + rmat @ task.region_center[i]))
    lateral = jnp.abs(loc) * (1.0 - jnp.abs(entry))
    inside = (
        jnp.all(lateral <= half + 0.01)
        & (loc @ entry <= jnp.abs(entry) @ half + 0.015)
        & (loc @ entry >= -(jnp.abs(entry) @ half) - 0.03)
    )
    return inside, _act(ee, ee + (rmat @ entry) * 0.05, 0.0, OPEN_CMD, 0.6)


__all__ = ["expert_action"]
