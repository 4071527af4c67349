"""Collision-proxy geometry for object and fixture templates.

Every movable object is one body with a free joint whose geoms are boxes (the MJX JAX backend has
no box-cylinder collision). A template fixes the *number and kind* of geoms (static topology);
their sizes and offsets are computed here from the object's extents and become traced
`geom_size` / `geom_pos` values, so objects of one template share a compiled program.

Fixtures are static bodies (poses traced through `body_pos`) with optional articulations
(drawer slides). Each fixture template declares its regions (named like LIBERO's BDDL regions,
with the fixture instance name as prefix) as boxes in one of its bodies' frames.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_cf.scenes.gripper import BIT_FINGER, BIT_OBJECT, BIT_WORLD

SHAPE_CLASSES = ("solid", "open_container", "flat", "fixture")
OBJECT_TEMPLATES = ("solid", "flat", "open_container", "basket")
GEOMS_PER_TEMPLATE = {"solid": 1, "flat": 1, "open_container": 5, "basket": 5}
SHAPE_OF_TEMPLATE = {"solid": 0, "flat": 2, "open_container": 1, "basket": 1}

# contype / conaffinity per geom role (static: part of the compiled topology).
#   base of an object: touched by fingers, rests on the world and on other objects.
#   wall of a bowl: touched by fingers only (cheap; nothing is put *in* a bowl in LIBERO).
#   wall of a basket: also blocks objects, so "in the basket" is physical.
ROLE_FILTER = {
    "base": (BIT_OBJECT, BIT_FINGER | BIT_OBJECT),
    "wall": (0, BIT_FINGER),
    "basket_wall": (BIT_OBJECT, BIT_FINGER | BIT_OBJECT),
    "world": (BIT_WORLD, BIT_OBJECT | BIT_FINGER),
}


def object_geoms(template: str, size) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Box geoms of an object template.

    Args:
      template: one of OBJECT_TEMPLATES.
      size: full extents (x, y, z) in metres; the body origin is the centre of this box.

    Returns:
      A list of (role, half_size f32[3], pos f32[3]) in the body frame; its length depends only on the
      template.
    """
    sx, sy, sz = (float(v) for v in size)
    if template in ("solid", "flat"):
        return [("base", np.array([sx, sy, sz]) / 2, np.zeros(3))]
    if template in ("open_container", "basket"):
        t = min(0.008, 0.1 * min(sx, sy))
        tb = min(0.01, 0.3 * sz)
        hz = (sz - tb) / 2
        wall_role = "basket_wall" if template == "basket" else "wall"
        return [
            ("base", np.array([sx / 2, sy / 2, tb / 2]), np.array([0, 0, -sz / 2 + tb / 2])),
            (wall_role, np.array([t / 2, sy / 2, hz]), np.array([-(sx / 2 - t / 2), 0, tb / 2])),
            (wall_role, np.array([t / 2, sy / 2, hz]), np.array([sx / 2 - t / 2, 0, tb / 2])),
            (wall_role, np.array([sx / 2 - t, t / 2, hz]), np.array([0, -(sy / 2 - t / 2), tb / 2])),
            (wall_role, np.array([sx / 2 - t, t / 2, hz]), np.array([0, sy / 2 - t / 2, tb / 2])),
        ]
    raise ValueError(f"unknown object template {template!r}; known: {OBJECT_TEMPLATES}")


def wall_thickness(size) -> float:
    """Wall thickness of an open container of these extents (the expert grasps this wall)."""
    return min(0.008, 0.1 * min(float(size[0]), float(size[1])))


@dataclasses.dataclass(frozen=True)
class Region:
    """A named box in a body's frame: `center` and `half` extents, metres."""

    name: str
    body: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Articulation:
    """A joint of a fixture that a predicate reads (open/close, turnon/turnoff)."""

    name: str  # region or fixture name the BDDL predicate uses
    joint: str
    body: str  # the moving body (touch target, handle)
    lo: float
    hi: float


@dataclasses.dataclass(frozen=True)
class FixtureBuild:
    xml: str
    regions: tuple[Region, ...]
    articulations: tuple[Articulation, ...]
    bodies: tuple[str, ...]  # body names whose geoms count as "this fixture" for touch


def _box(name, pos, half, role="world", rgba=(0.6, 0.45, 0.3, 1)):
    ct, ca = ROLE_FILTER[role]
    p = " ".join(f"{v:.5f}" for v in pos)
    h = " ".join(f"{v:.5f}" for v in half)
    c = " ".join(f"{v:.3f}" for v in rgba)
    return (
        f'<geom name="{name}" type="box" pos="{p}" size="{h}" contype="{ct}" conaffinity="{ca}" '
        f'rgba="{c}" friction="1 0.01 0.001"/>'
    )


def fixture(template: str, name: str, size, rgb) -> FixtureBuild:
    """MJCF for a fixture instance at the origin of a body named `name` (posed via body_pos).

    The body origin is the centre of the fixture's footprint on the table (z = 0 at its bottom).
    Fronts face -x (towards the robot).
    """
    sx, sy, sz = (float(v) for v in size)
    rgba = (*rgb, 1.0)
    if template == "cabinet":
        # Carcass below, one top drawer (slides towards -x), and a lid whose top is "top_side".
        drawer_h = 0.065
        lid = 0.012
        carcass_top = sz - lid - drawer_h
        dx, dy, dh = sx - 0.02, sy - 0.03, drawer_h - 0.006
        t = 0.008
        geoms = [
            _box(f"{name}_carcass", (0, 0, carcass_top / 2), (sx / 2, sy / 2, carcass_top / 2), rgba=rgba),
            _box(f"{name}_lid", (0, 0, sz - lid / 2), (sx / 2, sy / 2, lid / 2), rgba=rgba),
            _box(f"{name}_side_l", (0, -(sy / 2 - 0.006), carcass_top + drawer_h / 2), (sx / 2, 0.006, drawer_h / 2), rgba=rgba),
            _box(f"{name}_side_r", (0, sy / 2 - 0.006, carcass_top + drawer_h / 2), (sx / 2, 0.006, drawer_h / 2), rgba=rgba),
        ]
        dz = carcass_top + 0.003 + dh / 2  # drawer body origin: centre of the drawer box
        drawer = [
            _box(f"{name}_top_bottom", (0, 0, -dh / 2 + t / 2), (dx / 2, dy / 2, t / 2), rgba=rgba),
            _box(f"{name}_top_front", (-(dx / 2 - t / 2), 0, t / 2), (t / 2, dy / 2, dh / 2 - t / 2), rgba=rgba),
            _box(f"{name}_top_back", (dx / 2 - t / 2, 0, t / 2), (t / 2, dy / 2, dh / 2 - t / 2), rgba=rgba),
            _box(f"{name}_top_left", (0, -(dy / 2 - t / 2), t / 2), (dx / 2 - t, t / 2, dh / 2 - t / 2), rgba=rgba),
            _box(f"{name}_top_right", (0, dy / 2 - t / 2, t / 2), (dx / 2 - t, t / 2, dh / 2 - t / 2), rgba=rgba),
            _box(f"{name}_top_handle", (-(dx / 2 + 0.015), 0, 0.005), (0.01, 0.04, 0.008), rgba=(0.3, 0.3, 0.3, 1)),
        ]
        travel = 0.8 * dx
        xml = (
            f'<body name="{name}" pos="0 0 0">' + "".join(geoms)
            + f'<body name="{name}_top_drawer" pos="0 0 {dz:.5f}">'
            + f'<joint name="{name}_top_slide" type="slide" axis="-1 0 0" range="0 {travel:.4f}" damping="8" armature="0.05"/>'
            + '<inertial pos="0 0 0" mass="0.5" diaginertia="0.002 0.002 0.002"/>'
            + "".join(drawer) + "</body></body>"
        )
        regions = (
            Region(f"{name}_top_side", name, (0.0, 0.0, sz), (sx / 2 - 0.02, sy / 2 - 0.02, 0.02)),
            Region(f"{name}_top_region", f"{name}_top_drawer", (0.0, 0.0, -dh / 2 + t), (dx / 2 - t, dy / 2 - t, dh / 2)),
        )
        arts = (Articulation(f"{name}_top_region", f"{name}_top_slide", f"{name}_top_drawer", 0.0, travel),)
        return FixtureBuild(xml, regions, arts, (name, f"{name}_top_drawer"))
    if template == "stove":
        xml = f'<body name="{name}" pos="0 0 0">' + _box(f"{name}_base", (0, 0, sz / 2), (sx / 2, sy / 2, sz / 2), rgba=rgba) + "</body>"
        regions = (Region(f"{name}_cook_region", name, (0.0, 0.0, sz), (0.06, 0.06, 0.03)),)
        return FixtureBuild(xml, regions, (), (name,))
    raise ValueError(f"fixture template {template!r} has no collision proxy yet (supported: cabinet, stove)")
