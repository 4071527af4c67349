"""Collision-proxy geometry for object and fixture templates.

Every movable object is one body with a free joint whose geoms are boxes (the MJX JAX backend has
no box-cylinder collision). A template fixes the *number and kind* of geoms (static topology);
their sizes and offsets are computed here from the object's extents and become traced
`geom_size` / `geom_pos` values, so objects of one template share a compiled program.

`solid` and `flat` objects have two geoms: the body box and a handle box that only the fingers
touch. Objects without a handle (`HANDLES`) get a 1 mm handle hidden inside the body, so mugs,
moka pots and the frying pan (too wide for the 8 cm gripper) share the slots of boxes and plates
and are grasped by their handle. A handled object's body origin is the centre of its main body
(the cup, the pot, the pan's dish), not of the bounding box, as in LIBERO's assets.

Fixtures are static bodies, posed by the task (`body_pos`, `body_quat`: LIBERO's placement region
and yaw), with optional articulations. They are modelled in the local frame of the LIBERO asset they
stand for (cabinets and the microwave open towards local -y, the caddy's front is local -x, the
stove's knob is at the origin with the burner at +x), sized from the asset's collision boxes. Each
fixture template declares its regions (named like LIBERO's BDDL regions, with the fixture instance
name as prefix) as boxes in one of its bodies' frames, and its articulations (the joints the
open / close / turnon / turnoff predicates read) with the geometry the scripted expert needs
(handle point, outward normal, handle axis) in the moving body's frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_cf.scenes.gripper import BIT_FINGER, BIT_OBJECT, BIT_WORLD

SHAPE_CLASSES = ("solid", "open_container", "flat", "fixture")
OBJECT_TEMPLATES = ("solid", "flat", "open_container", "basket")
GEOMS_PER_TEMPLATE = {"solid": 2, "flat": 2, "open_container": 5, "basket": 5}
SHAPE_OF_TEMPLATE = {"solid": 0, "flat": 2, "open_container": 1, "basket": 1}
HANDLE_GEOM = 1  # index of the handle geom of solid / flat objects
NO_HANDLE_HALF = 5e-4  # half size of the hidden handle of objects without one
ROUND_FOOTPRINT = float(np.sqrt(np.pi / 4))

# contype / conaffinity per geom role (static: part of the compiled topology).
#   base of an object: touched by fingers, rests on the world and on other objects.
#   wall of a bowl / handle: touched by fingers only (cheap; nothing is put *in* a bowl in LIBERO).
#   wall of a basket: also blocks objects, so "in the basket" is physical.
#   world: the table and every fixture geom (fixtures never collide with each other).
ROLE_FILTER = {
    "base": (BIT_OBJECT, BIT_FINGER | BIT_OBJECT),
    "wall": (0, BIT_FINGER),
    "basket_wall": (BIT_OBJECT, BIT_FINGER | BIT_OBJECT),
    "world": (BIT_WORLD, BIT_OBJECT | BIT_FINGER),
}
# Contact parameters per object geom role. Handles and walls are held by the fingers against a
# torque about the fingers' closing axis (a mug hanging from its handle), which only torsional
# friction resists: condim 4 with a torsional coefficient (metres) well above the fingers'.
ROLE_CONTACT = {
    "base": 'friction="1.2 0.01 0.001"',
    "wall": 'condim="4" friction="1.2 0.04 0.001"',
    "basket_wall": 'friction="1.2 0.01 0.001"',
}


@dataclasses.dataclass(frozen=True)
class Handle:
    """A handle at one end of an object's long horizontal axis (the gripper closes across it).

    Attributes:
      axis: 0 = body x, 1 = body y: the axis the handle sticks out along.
      sign: +1 / -1: which end.
      length: how far it sticks out of the body, metres (part of the measured extent).
      thickness: extent across the handle (what the fingers squeeze), metres.
      height: fraction of the object's height the handle spans.
      z: centre height relative to the object's centre, as a fraction of its height.
      round_body: the body is round (a pan's dish): its square footprint has the equal area.
    """

    axis: int
    sign: float
    length: float
    thickness: float
    height: float
    z: float
    round_body: bool = False


_MUG = Handle(axis=0, sign=1.0, length=0.035, thickness=0.012, height=0.6, z=0.0)
HANDLES: dict[str, Handle] = {
    "porcelain_mug": _MUG,
    "red_coffee_mug": _MUG,
    "white_yellow_mug": _MUG,
    "libero_mug_green": _MUG,
    "libero_mug_yellow": _MUG,
    # LIBERO's moka pot: handle on +y, spout on -y; the octagonal body is 8.1 cm across.
    "moka_pot": Handle(axis=1, sign=1.0, length=0.04, thickness=0.013, height=0.4, z=0.15),
    # LIBERO's frying pan: 18 cm dish at the origin, a long handle on +x near the rim height.
    "chefmate_8_frypan": Handle(
        axis=0, sign=1.0, length=0.16, thickness=0.025, height=0.35, z=0.3, round_body=True
    ),
}


def object_geoms(
    template: str, size, handle: Handle | None = None
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Box geoms of an object template.

    Args:
      template: one of OBJECT_TEMPLATES.
      size: full extents (x, y, z) in metres; without a handle the body origin is the centre of
        this box, with one it is the centre of the body box (the extents minus the handle).
      handle: the category's handle (solid / flat only), or None.

    Returns:
      A list of (role, half_size f32[3], pos f32[3]) in the body frame; its length depends only on the
      template (GEOMS_PER_TEMPLATE).
    """
    sx, sy, sz = (float(v) for v in size)
    if template in ("solid", "flat"):
        if handle is None:
            # off the body origin: MuJoCo skips the transform of a geom compiled in its body's frame
            # (geom_sameframe), which would pin a per-task handle offset to the origin
            tiny = np.full(3, NO_HANDLE_HALF)
            return [
                ("base", np.array([sx, sy, sz]) / 2, np.zeros(3)),
                ("wall", tiny, np.array([0.0, 0.0, 1e-3])),
            ]
        a, b = handle.axis, 1 - handle.axis
        ext = np.array([sx, sy])
        body = ext.copy()
        if handle.round_body:
            body[:] = ext[b] * ROUND_FOOTPRINT
        else:
            body[a] = ext[a] - handle.length
        base_half = np.array([body[0] / 2, body[1] / 2, sz / 2])
        h_half = np.zeros(3)
        h_half[a] = handle.length / 2
        h_half[b] = handle.thickness / 2
        h_half[2] = handle.height * sz / 2
        h_pos = np.zeros(3)
        h_pos[a] = handle.sign * (body[a] / 2 + handle.length / 2)
        h_pos[2] = handle.z * sz
        return [("base", base_half, np.zeros(3)), ("wall", h_half, h_pos)]
    if template in ("open_container", "basket"):
        t = min(0.008, 0.1 * min(sx, sy))
        tb = min(0.01, 0.3 * sz)
        hz = (sz - tb) / 2
        wall_role = "basket_wall" if template == "basket" else "wall"
        return [
            ("base", np.array([sx / 2, sy / 2, tb / 2]), np.array([0, 0, -sz / 2 + tb / 2])),
            (wall_role, np.array([t / 2, sy / 2, hz]), np.array([-(sx / 2 - t / 2), 0, tb / 2])),
            (wall_role, np.array([t / 2, sy / 2, hz]), np.array([sx / 2 - t / 2, 0, tb / 2])),
            (
                wall_role,
                np.array([sx / 2 - t, t / 2, hz]),
                np.array([0, -(sy / 2 - t / 2), tb / 2]),
            ),
            (wall_role, np.array([sx / 2 - t, t / 2, hz]), np.array([0, sy / 2 - t / 2, tb / 2])),
        ]
    raise ValueError(f"unknown object template {template!r}; known: {OBJECT_TEMPLATES}")


def wall_thickness(size) -> float:
    """Wall thickness of an open container of these extents (the expert grasps this wall)."""
    return min(0.008, 0.1 * min(float(size[0]), float(size[1])))


# ------------------------------------------------------------------------------------ fixtures


@dataclasses.dataclass(frozen=True)
class Region:
    """A named box in a body's frame: `center` and `half` extents, metres.

    Attributes:
      entry: outward unit vector (body frame) of a side opening the region is reached through (the
        microwave); None: reached from above.
      gate: articulation that must be open to reach the region (a drawer, the microwave door).
      clearance: height (body frame) a carried object must clear to reach the region from above
        (the walls around it); None: the region's top.
    """

    name: str
    body: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    entry: tuple[float, float, float] | None = None
    gate: str | None = None
    clearance: float | None = None


ART_KINDS = ("slide", "door", "knob")


@dataclasses.dataclass(frozen=True)
class Articulation:
    """A joint of a fixture that a predicate reads (open/close, turnon/turnoff).

    The joint's normalized state (q - lo) / (hi - lo) is 0 closed / off and 1 open / on.

    Attributes:
      name: the region or fixture name the BDDL predicate uses.
      joint: joint name; body: the moving body (touch target, handle).
      kind: `slide` (drawer: hooked behind its handle bar and pulled, pushed shut), `door` (hinged:
        pushed shut on its outer face; the moving body's origin is on the hinge axis) or `knob`
        (grasped and turned by the gripper's yaw).
      handle: the expert's contact point in the moving body's frame: the handle bar centre
        (slide), a point on the door's outer face (door), the knob bar centre (knob).
      normal: outward unit vector (moving body frame): from the drawer front / door face towards
        the robot's side of it.
      lateral: the handle bar's long axis (moving body frame): closed fingers pushing or hooking
        (slide, door) line up with it; on a knob the fingers close across it, along `normal`.
      depth: half thickness of the handle bar along `normal` (0 for a door: `handle` is on the face).
      gap: free space behind the handle bar, along `normal` (the closed fingers hook in there).
      clearance: fixture height (its frame) to hover above while approaching.
      footprint: (x0, y0, x1, y1, z0) box of the moving part (moving body frame) and its bottom: an
        open drawer overhangs what stands below it, which must slide out before it is lifted.
    """

    name: str
    joint: str
    body: str
    lo: float
    hi: float
    kind: str = "slide"
    handle: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, -1.0, 0.0)
    lateral: tuple[float, float, float] = (1.0, 0.0, 0.0)
    depth: float = 0.0
    gap: float = 0.0
    clearance: float = 0.3
    footprint: tuple[float, float, float, float, float] | None = None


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


def _body(name, children, pos=(0.0, 0.0, 0.0), joint="", mass=0.5):
    p = " ".join(f"{v:.5f}" for v in pos)
    inertial = (
        f'<inertial pos="0 0 0" mass="{mass}" diaginertia="0.002 0.002 0.002"/>' if joint else ""
    )
    return f'<body name="{name}" pos="{p}">{joint}{inertial}{"".join(children)}</body>'


HANDLE_RGBA = (0.3, 0.3, 0.3, 1.0)
# LIBERO's cabinet asset (wooden and white cabinets share one XML): three drawers sliding along
# local -y by up to 16 cm; open >= 14 cm, closed <= 0.5 cm in LIBERO.
CABINET_DEPTH = 0.2
# drawer bottom heights of LIBERO's cabinet (height 0.2184), scaled with the category's height
CABINET_LEVELS = (("bottom", 0.0128), ("middle", 0.0814), ("top", 0.1511))
DRAWER_TRAVEL = 0.16
DRAWER_WALL = 0.062
# handle bar centre in front of the drawer front: the closed fingers hook in behind it
HANDLE_STANDOFF = 0.036
HANDLE_HALF = (0.045, 0.006, 0.008)


def _cabinet(name, size, rgba) -> FixtureBuild:
    """Carcass (lid and sides) and three drawers, each a slide articulation `<name>_<level>_region`.

    `size` is the category's measured extent; only its width (x) and height are used: the white
    cabinet's measured depth includes a drawer that was open when it was measured.
    """
    w, h = float(size[0]), float(size[2])
    d, y0 = CABINET_DEPTH, 0.02  # carcass spans local y in [y0 - d/2, y0 + d/2] = [-0.08, 0.12]
    lid = 0.006
    front = y0 - d / 2
    parts = [
        _box(f"{name}_lid", (0, y0, h - lid / 2), (w / 2, d / 2, lid / 2), rgba=rgba),
        _box(
            f"{name}_side_l",
            (-(w / 2 - 0.005), y0, (h - lid) / 2),
            (0.005, d / 2, (h - lid) / 2),
            rgba=rgba,
        ),
        _box(
            f"{name}_side_r",
            (w / 2 - 0.005, y0, (h - lid) / 2),
            (0.005, d / 2, (h - lid) / 2),
            rgba=rgba,
        ),
    ]
    regions, arts, bodies = [], [], [name]
    scale = h / 0.2184
    wi = w / 2 - 0.02  # inner half width of a drawer
    for level, b0 in CABINET_LEVELS:
        b = b0 * scale
        body = f"{name}_{level}_drawer"
        zc = b + DRAWER_WALL / 2
        handle_y = front - HANDLE_STANDOFF
        geoms = [
            _box(
                f"{name}_{level}_bottom",
                (0, y0 - 0.012, b + 0.004),
                (wi, d / 2 - 0.014, 0.004),
                rgba=rgba,
            ),
            _box(
                f"{name}_{level}_front",
                (0, front + 0.005, zc),
                (w / 2 - 0.012, 0.005, DRAWER_WALL / 2),
                rgba=rgba,
            ),
            _box(
                f"{name}_{level}_back",
                (0, y0 + d / 2 - 0.032, zc),
                (wi, 0.003, DRAWER_WALL / 2 - 0.004),
                rgba=rgba,
            ),
            _box(f"{name}_{level}_handle", (0, handle_y, zc), HANDLE_HALF, rgba=HANDLE_RGBA),
        ]
        joint = (
            f'<joint name="{name}_{level}_slide" type="slide" axis="0 -1 0" range="0 {DRAWER_TRAVEL}" '
            'damping="10" armature="0.02"/>'
        )
        parts.append(_body(body, geoms, joint=joint))
        inner_lo, inner_hi = front + 0.01, y0 + d / 2 - 0.035
        regions.append(
            Region(
                f"{name}_{level}_region",
                body,
                (0.0, (inner_lo + inner_hi) / 2, b + 0.008 + 0.03),
                (wi - 0.007, (inner_hi - inner_lo) / 2, 0.03),
                gate=f"{name}_{level}_region",
                clearance=b + DRAWER_WALL,
            )
        )
        arts.append(
            Articulation(
                f"{name}_{level}_region",
                f"{name}_{level}_slide",
                body,
                0.0,
                DRAWER_TRAVEL,
                kind="slide",
                handle=(0.0, handle_y, zc),
                normal=(0.0, -1.0, 0.0),
                lateral=(1.0, 0.0, 0.0),
                depth=HANDLE_HALF[1],
                gap=HANDLE_STANDOFF - HANDLE_HALF[1],
                clearance=h + 0.04,
                footprint=(-(w / 2 - 0.012), front, w / 2 - 0.012, y0 + d / 2 - 0.029, b),
            )
        )
        bodies.append(body)
    regions.append(
        Region(f"{name}_top_side", name, (0.0, y0, h), (w / 2 - 0.02, d / 2 - 0.02, 0.02))
    )
    return FixtureBuild(_body(name, parts), tuple(regions), tuple(arts), tuple(bodies))


def _microwave(name, rgba) -> FixtureBuild:
    """LIBERO's microwave: its collision boxes, a door hinged at local (-0.1725, -0.088) that opens
    outwards (towards -y) by up to 120 deg (LIBERO: open below -1.3 rad, closed above -0.005 rad;
    here the joint is mirrored so that + opens), the heating region inside (reached through the
    front) and the top side."""
    body = [
        ((-0.158, 0.0115, 0.0935), (0.0145, 0.09955, 0.0935)),  # side wall at the hinge
        ((0.118, 0.0115, 0.0935), (0.0545, 0.09955, 0.0935)),  # control panel block
        ((-0.0405, 0.0955, 0.0935), (0.1035, 0.015, 0.0935)),  # back
        ((-0.04, -0.0035, 0.1775), (0.1035, 0.0845, 0.0095)),  # top
        ((-0.04, -0.004, 0.012), (0.1035, 0.084, 0.012)),  # floor
        ((0.13, -0.0985, 0.0935), (0.0425, 0.012, 0.0935)),  # panel front
    ]
    parts = [_box(f"{name}_b{i}", p, hs, rgba=rgba) for i, (p, hs) in enumerate(body)]
    door_body = f"{name}_door"
    door = [
        _box(
            f"{name}_door_panel",
            (0.1295, -0.013, 0.096),
            (0.1295, 0.012, 0.0925),
            rgba=(0.2, 0.2, 0.22, 1),
        ),
        _box(f"{name}_door_handle", (0.2375, -0.054, 0.096), (0.01, 0.01, 0.065), rgba=HANDLE_RGBA),
    ]
    joint = f'<joint name="{name}_hinge" type="hinge" axis="0 0 -1" range="0 2.094" damping="0.5" armature="0.01"/>'
    parts.append(_body(door_body, door, pos=(-0.1725, -0.088, 0.0), joint=joint, mass=0.3))
    top = 0.187
    regions = (
        Region(
            f"{name}_heating_region",
            name,
            (-0.04, -0.004, 0.096),
            (0.1, 0.08, 0.072),
            entry=(0.0, -1.0, 0.0),
            gate=name,
        ),
        Region(f"{name}_top_side", name, (-0.04, 0.005, top), (0.12, 0.08, 0.02)),
    )
    arts = (
        Articulation(
            name,
            f"{name}_hinge",
            door_body,
            0.0,
            2.094,
            kind="door",
            handle=(0.2, -0.025, 0.096),
            normal=(0.0, -1.0, 0.0),
            lateral=(1.0, 0.0, 0.0),
            clearance=top + 0.05,
        ),
    )
    return FixtureBuild(_body(name, parts), regions, arts, (name, door_body))


def _stove(name, rgba) -> FixtureBuild:
    """LIBERO's flat stove: the knob at the origin, the burner (cook region) 15 cm along +x.

    The knob is a bar on top of the stove, a hinge about z that the gripper grasps and turns with
    its yaw (this embodiment's one rotation): normalized state > 0.5 (0.5 rad, LIBERO's turn-on
    threshold) is on.
    """
    top = 0.07
    parts = [_box(f"{name}_base", (0.0985, 0, top / 2), (0.1485, 0.095, top / 2), rgba=rgba)]
    knob_body = f"{name}_knob"
    bar = (0.006, 0.025, 0.0175)
    joint = f'<joint name="{name}_knob_hinge" type="hinge" axis="0 0 1" range="0 1.0" damping="0.3" armature="0.002"/>'
    parts.append(
        _body(
            knob_body,
            [_box(f"{name}_knob_bar", (0, 0, bar[2]), bar, rgba=(0.1, 0.1, 0.1, 1))],
            pos=(0, 0, top),
            joint=joint,
            mass=0.05,
        )
    )
    regions = (Region(f"{name}_cook_region", name, (0.15, 0.0, top), (0.075, 0.075, 0.03)),)
    arts = (
        Articulation(
            name,
            f"{name}_knob_hinge",
            knob_body,
            0.0,
            1.0,
            kind="knob",
            handle=(0.0, 0.0, bar[2]),
            normal=(1.0, 0.0, 0.0),
            lateral=(0.0, 1.0, 0.0),
            depth=bar[0],
            clearance=top + 2 * bar[2] + 0.05,
        ),
    )
    return FixtureBuild(_body(name, parts), regions, arts, (name, knob_body))


def _rack(name, rgba) -> FixtureBuild:
    """A bottle holder: a column with a cradle on top where a bottle stands upright.

    LIBERO's wine rack holds the bottle lying in a slanted slot at (0, -0.08, 0.22), which a
    gripper that only yaws cannot do; the cradle is at the same place, 20 cm up.
    """
    top, wall_h, inner, t = 0.20, 0.03, 0.032, 0.008
    cy = -0.08
    parts = [_box(f"{name}_column", (0, cy, top / 2), (0.04, 0.04, top / 2), rgba=rgba)]
    zc = top + wall_h / 2
    for i, (p, hs) in enumerate(
        [
            ((-(inner + t / 2), cy, zc), (t / 2, inner + t, wall_h / 2)),
            ((inner + t / 2, cy, zc), (t / 2, inner + t, wall_h / 2)),
            ((0, cy - (inner + t / 2), zc), (inner, t / 2, wall_h / 2)),
            ((0, cy + inner + t / 2, zc), (inner, t / 2, wall_h / 2)),
        ]
    ):
        parts.append(_box(f"{name}_cradle{i}", p, hs, rgba=rgba))
    regions = (
        Region(
            f"{name}_top_region",
            name,
            (0.0, cy, top),
            (inner - 0.002, inner - 0.002, 0.03),
            clearance=top + wall_h,
        ),
    )
    return FixtureBuild(_body(name, parts), regions, (), (name,))


def _caddy(name, rgba) -> FixtureBuild:
    """LIBERO's desk caddy (front is local -x): front and back compartments in the middle, left
    and right ones at the ends (LIBERO's region boxes), with walls that block objects. The back
    panel is the caddy's full height; dividers are low enough for the fingers holding a book."""
    hx, hy, floor, t = 0.0755, 0.2169, 0.005, 0.008
    walls = [
        ("floor", (0, 0, floor / 2), (hx, hy, floor / 2)),
        ("front", (-(hx - t / 2), 0, 0.045), (t / 2, hy, 0.045)),
        ("back", (hx - t / 2, 0, 0.0835), (t / 2, hy, 0.0835)),
        ("side_r", (0, -(hy - t / 2), 0.0625), (hx - t, t / 2, 0.0625)),
        ("side_l", (0, hy - t / 2, 0.0625), (hx - t, t / 2, 0.0625)),
        ("div_r", (0, -0.0717, 0.045), (hx - t, 0.004, 0.045)),
        ("div_l", (0, 0.0717, 0.045), (hx - t, 0.004, 0.045)),
        ("div_fb", (0.0013, 0, 0.045), (0.003, 0.0677, 0.045)),
    ]
    parts = [_box(f"{name}_{n}", p, hs, rgba=rgba) for n, p, hs in walls]
    regions = (
        Region(
            f"{name}_right_contain_region",
            name,
            (0.0063, -0.1434, floor + 0.06),
            (0.062, 0.062, 0.06),
            clearance=0.125,
        ),
        Region(
            f"{name}_left_contain_region",
            name,
            (0.0063, 0.1455, floor + 0.06),
            (0.062, 0.062, 0.06),
            clearance=0.125,
        ),
        Region(
            f"{name}_back_contain_region",
            name,
            (0.0336, -0.0006, floor + 0.06),
            (0.02775, 0.062, 0.06),
            clearance=0.167,
        ),
        Region(
            f"{name}_front_contain_region",
            name,
            (-0.031, -0.0006, 0.0405),
            (0.02775, 0.062, 0.036),
            clearance=0.09,
        ),
    )
    return FixtureBuild(_body(name, parts), regions, (), (name,))


def fixture(template: str, name: str, size, rgb) -> FixtureBuild:
    """MJCF for a fixture instance in a body named `name` (posed via body_pos / body_quat).

    The body origin is the origin of the LIBERO asset's frame, at the bottom (z = 0 on the table).
    """
    rgba = (*rgb, 1.0)
    if template == "cabinet":
        return _cabinet(name, size, rgba)
    if template == "stove":
        return _stove(name, rgba)
    if template == "microwave":
        return _microwave(name, rgba)
    if template == "rack":
        return _rack(name, rgba)
    if template == "caddy":
        return _caddy(name, rgba)
    raise ValueError(
        f"fixture template {template!r} has no collision proxy (supported: cabinet, stove, microwave, rack, caddy; "
        "workspaces ('table') are the ground plane)"
    )
