"""The expert's grasp choice next to neighbours, on hand-built poses (no scene compile).

The case is LIBERO-Object's tomato sauce (task 5) with the orange juice carton lying beside it, as
in the seeds where the plain grasp's right finger came down on the carton."""

from __future__ import annotations

import types

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_cf.expert import expert
from mjx_cf.scenes import gripper

TOMATO = (0.0622, 0.0762, 0.0616)  # collision sizes from libero_objects.json
CARTON = (0.0531, 0.1312, 0.0525)
BASKET = (0.1695, 0.1573, 0.1415)


def _rot(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], np.float32)


def _case(objects):
    """(env, state) stand-ins for slots = [(size, xyz, yaw), ...]: body i + 1 is slot i."""
    n = len(objects)
    xpos = np.zeros((n + 1, 3), np.float32)
    xmat = np.tile(np.eye(3, dtype=np.float32), (n + 1, 1, 1))
    for i, (_, p, yaw) in enumerate(objects):
        xpos[i + 1], xmat[i + 1] = p, _rot(yaw)
    env = types.SimpleNamespace(
        scene=types.SimpleNamespace(slot_body=np.arange(1, n + 1, dtype=np.int32), num_slots=n)
    )
    task = types.SimpleNamespace(
        size=jnp.asarray([o[0] for o in objects], jnp.float32), present=jnp.ones(n, bool)
    )
    state = types.SimpleNamespace(
        task=task, data=types.SimpleNamespace(xpos=jnp.asarray(xpos), xmat=jnp.asarray(xmat))
    )
    return env, state


def _grasp(objects):
    env, state = _case(objects)
    xy = jnp.asarray(objects[0][1][:2], jnp.float32)
    z = objects[0][1][2] + TOMATO[2] / 2 - 0.025
    yaw = objects[0][2]  # the tomato's narrow side is its x: the jaw closes along it
    g, g_yaw = expert._clear_grasp(env, state, 0, xy, jnp.float32(yaw), jnp.bool_(True), z)
    return np.asarray(g), float(g_yaw)


def _finger_points(g, yaw, n=9):
    """Points covering both open fingers' footprints (world xy)."""
    u = np.array([np.cos(yaw), np.sin(yaw)])
    v = np.array([-u[1], u[0]])
    fx, fy = gripper.FINGER_HALF[:2]
    a, b = np.meshgrid(np.linspace(-fx, fx, n), np.linspace(-fy, fy, n))
    pts = []
    for sgn in (-1, 1):
        c = g + sgn * (gripper.FINGER_OPEN + fx) * u
        pts.append(c + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v)
    return np.concatenate(pts)


def _distance_to_box(pts, size, xyz, yaw):
    """Distance of each point to a box's footprint (0 inside), computed pointwise."""
    loc = (pts - np.asarray(xyz[:2])) @ _rot(yaw)[:2, :2]
    out = np.maximum(np.abs(loc) - np.asarray(size[:2]) / 2, 0.0)
    return np.linalg.norm(out, axis=1)


def test_plain_grasp_is_kept_when_nothing_is_near():
    tomato = (TOMATO, (0.05, -0.10, TOMATO[2] / 2), 0.0)
    carton = (CARTON, (0.12, -0.30, CARTON[2] / 2), 0.0)  # 20 cm away
    g, yaw = _grasp([tomato, carton])
    np.testing.assert_array_equal(g, np.asarray(tomato[1][:2], np.float32))
    assert yaw == 0.0


@pytest.mark.parametrize("carton_yaw", [0.0, 0.3])
def test_fingers_come_down_clear_of_a_carton_beside_the_subject(carton_yaw):
    # seed 11 of LIBERO-Object task 5: the plain grasp's right finger overlaps the carton by 2 cm
    tomato = (TOMATO, (0.056, -0.122, TOMATO[2] / 2), 0.0)
    carton = (CARTON, (0.118, -0.177, CARTON[2] / 2), carton_yaw)
    plain = _finger_points(np.asarray(tomato[1][:2]), 0.0)
    assert _distance_to_box(plain, *carton).min() == 0.0  # the plain grasp lands on it
    g, yaw = _grasp([tomato, carton])
    clear = _distance_to_box(_finger_points(g, yaw), *carton).min()
    assert clear > 1e-3, clear  # (2.5 mm at yaw 0: the most any grasp across the tomato leaves)
    # still a grasp across the tomato: both fingers over its long side, the jaw wide enough
    loc = (g - np.asarray(tomato[1][:2])) @ _rot(0.0)[:2, :2]
    assert abs(loc[0]) < 1e-6 and abs(loc[1]) + gripper.FINGER_HALF[1] <= TOMATO[1] / 2
    assert TOMATO[0] * np.cos(yaw) + TOMATO[1] * abs(np.sin(yaw)) < 2 * gripper.FINGER_OPEN


def test_a_basket_around_the_subject_and_low_objects_are_no_obstacles():
    tomato = (TOMATO, (0.0, 0.25, 0.02 + TOMATO[2] / 2), 0.0)
    basket = (BASKET, (0.0, 0.26, BASKET[2] / 2), 0.0)  # the tomato sits in it
    butter = ((0.0762, 0.0395, 0.0174), (0.06, 0.20, 0.0087), 0.0)  # under the fingertips
    g, yaw = _grasp([tomato, basket, butter])
    np.testing.assert_array_equal(g, np.asarray(tomato[1][:2], np.float32))
    assert yaw == 0.0


def _grid(c, a, h, n=40):
    t = np.linspace(-1, 1, n)
    uv = np.stack(np.meshgrid(t, t), -1).reshape(-1, 2)
    return c + (uv * h) @ a


def test_rect_gap_is_positive_exactly_when_rectangles_are_apart():
    rng = np.random.default_rng(0)
    seen = {"apart": 0, "overlap": 0}
    for _ in range(300):
        c1, c2 = rng.uniform(-0.06, 0.06, (2, 2))
        y1, y2 = rng.uniform(-np.pi, np.pi, 2)
        h1, h2 = rng.uniform(0.005, 0.04, (2, 2))
        a1, a2 = _rot(y1)[:2, :2].T, _rot(y2)[:2, :2].T  # rows: the rectangles' axes
        gap = float(expert._rect_gap(c1, a1, h1, c2, a2, h2))
        p1, p2 = _grid(c1, a1, h1), _grid(c2, a2, h2)
        overlap = np.any(np.all(np.abs((p1 - c2) @ a2.T) <= h2, axis=1)) or np.any(
            np.all(np.abs((p2 - c1) @ a1.T) <= h1, axis=1)
        )
        if gap > 1e-4:  # apart, and never farther apart than they are
            seen["apart"] += 1
            assert not overlap
            assert _distance_to_box(p1, 2 * h2, c2, y2).min() >= gap - 1e-5
        elif gap < -3e-3:  # every axis overlaps by 3 mm: the rectangles intersect
            seen["overlap"] += 1
            assert overlap
    assert min(seen.values()) > 30, seen


def test_block_gap_sees_what_the_closed_fingers_would_come_down_on():
    """The room behind a pushed subject: an object in the fingers' z span and footprint blocks,
    one below the span or beside the fingers does not."""
    carton = (CARTON, (0.10, 0.0, CARTON[2] / 2), 0.0)
    env, state = _case([carton])
    st = types.SimpleNamespace(fixture_boxes=np.zeros(0, np.int32))
    fx2 = 2 * gripper.FINGER_HALF[0]

    def gap(x, z_lo):
        return float(
            expert._block_gap(env, state, st, jnp.array([x, 0.0]), 0.0, z_lo, z_lo + 0.05, -1)
        )

    edge = 0.10 - CARTON[0] / 2  # the carton's near face
    assert gap(edge - fx2 - 0.01, 0.003) == pytest.approx(0.01, abs=1e-6)  # 1 cm in front of it
    assert gap(edge, 0.003) < 0  # on it
    assert gap(edge, CARTON[2] + 0.001) == np.inf  # above it
    excluded = expert._block_gap(env, state, st, jnp.array([edge, 0.0]), 0.0, 0.003, 0.053, 0)
    assert float(excluded) == np.inf  # the pushed subject itself is no obstacle


# ------------------------------------------------------------------ gates under the demos' noise
# DART noise moves the mount ~5 mm a step, more than the fine tolerance (4 mm). The approach gate
# and the closing gate have a wider band once engaged, so that a noisy demo does not flicker
# between descending and rising, or closing and re-opening, at a handle or knob.

TARGET = jnp.array([0.1, 0.2, 0.05])
SAFE = 0.12  # hover height of the approach


def _approach_at(offset_xy, z):
    ee = TARGET + jnp.array([offset_xy, 0.0, z - TARGET[2]])
    return expert._approach(ee, 0.0, TARGET, 0.0, SAFE, expert.XY_TOL_FINE, expert.OPEN_CMD)


def test_a_low_approach_goes_on_for_a_fine_target_a_few_mm_off():
    tol = expert.XY_TOL_FINE
    off = 1.5 * tol  # out of the strict gate, in the wider one
    # at the target's height: it counts as there (the grasp may start) and holds its height
    a, at = _approach_at(off, TARGET[2])
    assert bool(at) and abs(float(a[2])) < 1e-6 and float(a[0]) < 0  # corrects x towards it
    # halfway down: it goes on down, correcting xy on the way
    a, at = _approach_at(off, TARGET[2] + 0.03)
    assert not bool(at) and float(a[2]) < 0 and float(a[0]) < 0
    # from the hover height the strict gate decides: not aligned, so it moves over first
    a, at = _approach_at(off, SAFE)
    assert not bool(at) and abs(float(a[2])) < 1e-6
    # beyond the wider band, low: it rises to realign (the old behaviour, kept)
    a, at = _approach_at(expert.NEAR_FACTOR * tol + 0.002, TARGET[2] + 0.03)
    assert not bool(at) and float(a[2]) > 0


def test_closing_goes_on_near_the_grasp_point_and_stops_after_a_miss():
    tol = expert.XY_TOL_FINE
    near = TARGET + jnp.array([2.5 * tol, 0.0, 0.0])  # out of the start gate, in the closing one
    far = TARGET + jnp.array([expert.CLOSING_FACTOR * tol + 0.002, 0.0, 0.0])
    assert bool(expert._closing(near, TARGET, tol, 0.5, 0.85))
    assert not bool(expert._closing(near, TARGET, tol, 0.9, 0.85))  # not begun: still open
    assert not bool(expert._closing(near, TARGET, tol, 0.01, 0.85))  # closed on nothing: a miss
    assert not bool(expert._closing(far, TARGET, tol, 0.5, 0.85))  # pushed away: start again
