"""Layouts -> MJX programs, grouped into topology buckets.

A *bucket* is the static topology shared by many tasks: the fixture instances and, per object
template, a number of object slots. Tasks of one bucket differ only in traced values
(`TaskParams`: which slots are present, their sizes, colours, masses, placement regions, the
fixture poses, and the encoded faithful / biased goals), so a whole suite runs as one vmapped
program per bucket. `bucket_key(task)` decides the bucket; `build_scene(key)` compiles it
(MjSpec -> MjModel -> mjx.Model) once; `task_params(scene, task)` encodes a task for it.

Static (a change recompiles): the slots and their templates, the fixtures, the physics options.
Traced: everything in `TaskParams`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_cf.scenes import gripper, templates
from mjx_cf.scenes.layouts import Layout, get_layout, load_categories
from mjx_cf.scenes.registry import task_init, task_instances

if TYPE_CHECKING:
    from mjx_cf.scenes.registry import TaskSpec

NUM_TOKENS = 10
NUM_FEATURES = 16
MAX_PREDICATES = 3
MAX_REGIONS = 24
MAX_TARGETS = 2
TIMESTEP = 0.005
SUBSTEPS = 10  # 20 Hz control
# MJX runs every candidate geom pair's narrowphase each step; ~170 box-box pairs per scene.
# With this cap, per collision group only the nearest pairs (bounding spheres) are computed.
MAX_GEOM_PAIRS = 24
PARK_XY = (1.5, 1.5)  # absent objects rest here, far from everything
FIXTURE_PARK_STEP = 1.0  # absent fixtures of a union: a row at y = -PARK_XY[1], 1 m apart

_WORKSPACES = ("main_table", "floor", "kitchen_table", "living_room_table", "study_table", "table")
OPS = ("none", "on", "in", "open", "close", "turnon", "turnoff")
SUPPORT_TABLE = -1
FIXTURE_SITE_JITTER = 0.01  # metres
ROUND_TEMPLATES = ("open_container", "flat")
ROUND_FOOTPRINT = float(np.sqrt(np.pi / 4))


class SceneError(ValueError):
    """A layout or task cannot be compiled; the message names the field and the fix."""


@dataclasses.dataclass(frozen=True)
class BucketKey:
    """Static topology: fixtures (instance name, category) and object-slot counts per template."""

    fixtures: tuple[tuple[str, str], ...]
    slots: tuple[tuple[str, int], ...]  # (template, count), sorted by template

    @property
    def name(self) -> str:
        fx = "+".join(c for _, c in self.fixtures) or "table"
        sl = ",".join(f"{t}x{n}" for t, n in self.slots)
        return f"{fx}|{sl}"


def proxy_size(category: str) -> np.ndarray:
    """Full extents of a category's box proxy.

    Round objects (bowls, ramekins, plates: LIBERO's open containers and flat objects other than
    baskets) get the square footprint of equal area (side = diameter * sqrt(pi / 4)), so two
    proxies overlap where the real round objects would not only rarely.
    """
    size = np.asarray(load_categories()[category].size, np.float32).copy()
    if _template_of(category) in ROUND_TEMPLATES and category not in templates.HANDLES:
        size[:2] *= ROUND_FOOTPRINT
    return size


def _template_of(category: str) -> str:
    tpl = load_categories()[category].template
    if category.endswith("basket"):
        return "basket"
    if tpl not in templates.OBJECT_TEMPLATES:
        raise SceneError(
            f"category {category!r}: template {tpl!r} is not an object template {templates.OBJECT_TEMPLATES}"
        )
    return tpl


def task_objects(task: TaskSpec, layout: Layout | None = None) -> list[tuple[str, str]]:
    """(instance name, category) of the movable objects present in a task."""
    cats = load_categories()
    return [
        (i.name, i.category)
        for i in task_instances(task, layout or get_layout(task.layout))
        if i.category in cats and cats[i.category].kind == "object"
    ]


def task_fixtures(task: TaskSpec, layout: Layout | None = None) -> tuple[tuple[str, str], ...]:
    """(instance name, category) of the fixtures with a collision proxy (the table is implicit)."""
    layout = layout or get_layout(task.layout)
    return tuple(
        (f.name, f.category) for f in layout.fixtures if _fixture_template(f.category) != "table"
    )


def _fixture_template(category: str) -> str:
    cats = load_categories()
    if category not in cats:
        return "table" if category.endswith("table") or category == "floor" else category
    return cats[category].template


def bucket_key(task: TaskSpec, layout: Layout | None = None) -> BucketKey:
    """The static topology a task needs (fixtures and object-slot counts per template)."""
    counts: dict[str, int] = {}
    for _, cat in task_objects(task, layout):
        t = _template_of(cat)
        counts[t] = counts.get(t, 0) + 1
    return BucketKey(task_fixtures(task, layout), tuple(sorted(counts.items())))


def merge_keys(keys: Sequence[BucketKey]) -> list[BucketKey]:
    """Groups keys with the same fixtures into one bucket with the max slot count per template."""
    by_fixtures: dict[tuple, list[BucketKey]] = {}
    for k in keys:
        by_fixtures.setdefault(k.fixtures, []).append(k)
    return [union_key(group) for group in by_fixtures.values()]


def union_key(keys: Sequence[BucketKey]) -> BucketKey:
    """One bucket that holds the tasks of every key: the fixtures of all (in order of first
    appearance) and the max slot count per template. A task of one of `keys` runs in it with
    the fixtures its layout lacks parked out of reach and hidden from the policy
    (`task_params(..., own=key)`)."""
    fixtures = tuple(dict.fromkeys(f for k in keys for f in k.fixtures))
    slots: dict[str, int] = {}
    for k in keys:
        for t, n in k.slots:
            slots[t] = max(slots.get(t, 0), n)
    return BucketKey(fixtures, tuple(sorted(slots.items())))


def num_tokens(key: BucketKey) -> int:
    """Observation tokens a bucket's scene fills: its object slots and fixtures."""
    return sum(n for _, n in key.slots) + len(key.fixtures)


@struct.dataclass
class TaskParams:
    """Everything that distinguishes one task of a bucket from another. All leaves are arrays."""

    present: jax.Array  # bool[S]
    # the task's own bucket (the one its layout makes; = this bucket unless several are packed
    # into one, `union_key`): which row of the placement draws each slot takes, and which
    # token of [slots, fixtures, one zero token] fills each observation position, so a task
    # starts and is observed as in its own bucket
    slot_draw: jax.Array  # i32[S]
    token_src: jax.Array  # i32[NUM_TOKENS]
    size: jax.Array  # f32[S, 3] full extents
    rgb: jax.Array  # f32[S, 3]
    shape: jax.Array  # f32[S, 4] shape-class one-hot
    # placement: a uniform box in a region's frame, or on top of another slot
    place_region: jax.Array  # i32[S] region index (for SUPPORT_TABLE objects)
    place_support: jax.Array  # i32[S] slot index to stack on, or -1
    place_yaw: jax.Array  # f32[S, 2] yaw range
    place_depth: jax.Array  # i32[S] stacking depth (0 on a region)
    # regions table: body id, centre and half extents in that body's frame
    region_body: jax.Array  # i32[R]
    region_center: jax.Array  # f32[R, 3]
    region_half: jax.Array  # f32[R, 3]
    region_xy_box: jax.Array  # f32[R, 4] placement box (xmin, ymin, xmax, ymax) in the body frame
    # fixtures
    fixture_pos: jax.Array  # f32[NF, 3]
    fixture_present: jax.Array  # bool[NF] in the task's layout (else parked, not observed)
    art_init: jax.Array  # f32[NA] normalized initial articulation state
    # goals: [0] faithful, [1] biased
    pred_op: jax.Array  # i32[2, P]
    pred_subj: jax.Array  # i32[2, P] slot (on/in) or articulation index
    pred_target_slot: jax.Array  # i32[2, P] slot index or -1
    pred_target_region: jax.Array  # i32[2, P] region index or -1
    targets: jax.Array  # i32[2, MAX_TARGETS] touch-target indices into slots+articulations, -1 pad
    # model arrays for this task (replace the bucket's nominal values)
    geom_size: jax.Array
    geom_pos: jax.Array
    geom_rbound: jax.Array
    geom_aabb: jax.Array
    body_mass: jax.Array
    body_inertia: jax.Array
    body_pos: jax.Array
    body_quat: jax.Array  # fixtures take their LIBERO placement yaw
    task_id: jax.Array  # i32 scalar, index into the suite


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled bucket: host model, device model and every static index the env needs."""

    key: BucketKey
    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    slot_templates: tuple[str, ...]
    slot_body: np.ndarray  # i32[S]
    slot_qpos: np.ndarray  # i32[S] qpos address of each free joint
    slot_geoms: tuple[np.ndarray, ...]  # geom ids per slot
    geom_owner: (
        np.ndarray
    )  # i32[ngeom] touch-target index (slots, then articulations, then fixtures) or -1
    finger_geoms: np.ndarray  # i32[2]
    gripper_qpos: np.ndarray  # i32[6]
    fixture_names: tuple[str, ...]
    fixture_body: np.ndarray  # i32[NF]
    fixture_size: np.ndarray  # f32[NF, 3]
    fixture_rgb: np.ndarray  # f32[NF, 3]
    fixture_art: np.ndarray  # i32[NF] first articulation index of the fixture or -1
    art_names: tuple[str, ...]
    art_qpos: np.ndarray  # i32[NA]
    art_range: np.ndarray  # f32[NA, 2]
    art_body: np.ndarray  # i32[NA]
    art_fixture: np.ndarray  # i32[NA] the fixture each articulation belongs to
    articulations: tuple[templates.Articulation, ...]  # handle geometry etc. (the expert reads it)
    fixed_regions: tuple[templates.Region, ...]  # regions defined by fixtures (static)
    xml: str = ""  # the MJCF the model was compiled from (the Warp backend adds its sensors to it)

    @property
    def num_slots(self) -> int:
        return len(self.slot_templates)

    @property
    def num_targets(self) -> int:
        return self.num_slots + len(self.art_names) + len(self.fixture_names)

    @property
    def target_root(self) -> np.ndarray:
        """i32[num_targets] each touch target's root object: itself, or for an articulation (a
        drawer, a door, a knob) its fixture — touching a drawer touches the cabinet, as the
        reference's "root body of the subject" rule says."""
        s, na = self.num_slots, len(self.art_names)
        root = np.arange(self.num_targets, dtype=np.int32)
        root[s : s + na] = s + na + self.art_fixture
        return root


def _bucket_categories(key: BucketKey) -> dict[str, str]:
    """A nominal category per template, used only for the MJCF's default sizes."""
    nominal = {
        "solid": "cookies",
        "flat": "plate",
        "open_container": "akita_black_bowl",
        "basket": "basket",
    }
    return nominal


def _object_body_xml(slot: int, template: str, size, rgb) -> str:
    parts = []
    for j, (role, half, pos) in enumerate(templates.object_geoms(template, size)):
        ct, ca = templates.ROLE_FILTER[role]
        parts.append(
            f'<geom name="slot{slot}_g{j}" type="box" size="{half[0]:.5f} {half[1]:.5f} {half[2]:.5f}" '
            f'pos="{pos[0]:.5f} {pos[1]:.5f} {pos[2]:.5f}" contype="{ct}" conaffinity="{ca}" '
            f'{templates.ROLE_CONTACT[role]} rgba="{rgb[0]:.3f} {rgb[1]:.3f} {rgb[2]:.3f} 1" '
            f'solref="0.01 1" solimp="0.95 0.99 0.001"/>'
        )
    x = PARK_XY[0] + 0.3 * slot
    return (
        f'<body name="slot{slot}" pos="{x} {PARK_XY[1]} {size[2] / 2:.4f}"><freejoint name="slot{slot}_free"/>'
        f'<inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>'
        + "".join(parts)
        + "</body>"
    )


def _slot_templates(key: BucketKey) -> tuple[str, ...]:
    return tuple(t for t, n in key.slots for _ in range(n))


@functools.cache
def build_scene(key: BucketKey) -> Scene:
    """Compiles a bucket: MJCF -> MjSpec -> MjModel -> mjx.Model, and resolves every id once."""
    cats = load_categories()
    nominal = _bucket_categories(key)
    slot_templates = _slot_templates(key)
    bodies = []
    for i, tpl in enumerate(slot_templates):
        bodies.append(_object_body_xml(i, tpl, proxy_size(nominal[tpl]), cats[nominal[tpl]].rgb))
    fixture_builds = []
    for fname, fcat in key.fixtures:
        c = cats[fcat]
        fb = templates.fixture(c.template, fname, c.size, c.rgb)
        fixture_builds.append(fb)
        bodies.append(fb.xml)
    g_body, g_act = gripper.mjcf()
    wct, wca = templates.ROLE_FILTER["world"]
    xml = f"""<mujoco model="{key.name}">
  <compiler angle="radian" autolimits="true"/>
  <custom><numeric name="max_geom_pairs" data="{MAX_GEOM_PAIRS}"/></custom>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="pyramidal" iterations="6" ls_iterations="8">
    <flag eulerdamp="disable"/>
  </option>
  <worldbody>
    <geom name="table" type="plane" size="3 3 0.1" contype="{wct}" conaffinity="{wca}" rgba="0.8 0.75 0.7 1"/>
    {g_body}
    {"".join(bodies)}
  </worldbody>
  <actuator>{g_act}</actuator>
</mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)
    mj_model = spec.compile()
    # this process's first device: MJX's default, jax.devices()[0], belongs to process 0 in a
    # multi-process run, and an array there cannot be read (or closed over) by the others
    mx = mjx.put_model(mj_model, device=jax.local_devices()[0])

    def bid(n):
        return mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, n)

    def jid(n):
        return mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, n)

    slot_body = np.array([bid(f"slot{i}") for i in range(len(slot_templates))], np.int32)
    slot_qpos = np.array(
        [mj_model.jnt_qposadr[jid(f"slot{i}_free")] for i in range(len(slot_templates))], np.int32
    )
    slot_geoms = tuple(np.nonzero(mj_model.geom_bodyid == b)[0].astype(np.int32) for b in slot_body)
    art = [a for fb in fixture_builds for a in fb.articulations]
    art_qpos = np.array([mj_model.jnt_qposadr[jid(a.joint)] for a in art], np.int32)
    fixture_body = np.array([bid(n) for n, _ in key.fixtures], np.int32)
    geom_owner = -np.ones(mj_model.ngeom, np.int32)
    for i, gs in enumerate(slot_geoms):
        geom_owner[gs] = i
    n_s, n_a = len(slot_templates), len(art)
    for k, a in enumerate(art):
        geom_owner[mj_model.geom_bodyid == bid(a.body)] = n_s + k
    for k, fb in enumerate(fixture_builds):
        for bname in fb.bodies:
            sel = (mj_model.geom_bodyid == bid(bname)) & (geom_owner < 0)
            geom_owner[sel] = n_s + n_a + k
    art_fixture = np.array(
        [k for k, fb in enumerate(fixture_builds) for _ in fb.articulations], np.int32
    )
    fixture_art = []
    for fb in fixture_builds:
        first = next((i for i, a in enumerate(art) if a in fb.articulations), -1)
        fixture_art.append(first)
    return Scene(
        key=key,
        mj_model=mj_model,
        mjx_model=mx,
        slot_templates=slot_templates,
        slot_body=slot_body,
        slot_qpos=slot_qpos,
        slot_geoms=slot_geoms,
        geom_owner=geom_owner,
        finger_geoms=np.array(
            [
                mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, g)
                for g in gripper.FINGER_GEOMS
            ],
            np.int32,
        ),
        gripper_qpos=np.array(
            [mj_model.jnt_qposadr[jid(j)] for j in gripper.MOUNT_JOINTS + gripper.FINGER_JOINTS],
            np.int32,
        ),
        fixture_names=tuple(n for n, _ in key.fixtures),
        fixture_body=fixture_body,
        fixture_size=np.array([cats[c].size for _, c in key.fixtures], np.float32).reshape(-1, 3),
        fixture_rgb=np.array([cats[c].rgb for _, c in key.fixtures], np.float32).reshape(-1, 3),
        fixture_art=np.array(fixture_art, np.int32),
        art_names=tuple(a.name for a in art),
        art_qpos=art_qpos,
        art_range=np.array([[a.lo, a.hi] for a in art], np.float32).reshape(-1, 2),
        art_body=np.array([bid(a.body) for a in art], np.int32),
        art_fixture=art_fixture,
        articulations=tuple(art),
        fixed_regions=tuple(r for fb in fixture_builds for r in fb.regions),
        xml=xml,
    )


def _box_inertia(mass: float, size) -> np.ndarray:
    sx, sy, sz = size
    return mass / 12.0 * np.array([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])


def _region_index(regions: list[templates.Region], name: str, where: str) -> int:
    for i, r in enumerate(regions):
        if r.name == name:
            return i
    import difflib

    close = difflib.get_close_matches(name, [r.name for r in regions], n=3)
    raise SceneError(f"{where}: unknown region {name!r}; closest: {close}")


def slot_assignment(scene: Scene, task: TaskSpec, layout: Layout | None = None) -> dict[str, int]:
    """Instance name -> slot index: objects fill the slots of their template in order."""
    return _assign_slots(scene.key, task, layout)


def _assign_slots(key: BucketKey, task: TaskSpec, layout: Layout | None) -> dict[str, int]:
    templates_ = _slot_templates(key)
    free = {t: [i for i, s in enumerate(templates_) if s == t] for t in set(templates_)}
    slot_of: dict[str, int] = {}
    for name, cat in task_objects(task, layout):
        tpl = _template_of(cat)
        if not free.get(tpl):
            raise SceneError(
                f"task {task.suite}/{task.name}: object {name!r} ({tpl}) does not fit bucket {key.name}"
            )
        slot_of[name] = free[tpl].pop(0)
    return slot_of


def target_names(scene: Scene, task: TaskSpec, layout: Layout | None = None) -> list[str]:
    """Touch-target index -> instance name (slots, then articulations, then fixtures)."""
    names = [""] * scene.num_slots
    for name, s in slot_assignment(scene, task, layout).items():
        names[s] = name
    return names + list(scene.art_names) + list(scene.fixture_names)


def task_params(
    scene: Scene,
    task: TaskSpec,
    task_id: int = 0,
    layout: Layout | None = None,
    own: BucketKey | None = None,
) -> TaskParams:
    """Encodes one task for a compiled bucket (host-side numpy; stack several for a suite).

    `own`: the bucket the task would run in alone (default: this one). In a union of buckets
    (`union_key`) the task's placement draws and observation tokens follow `own`'s slot and
    token order, so its trials start from the same states and its policy sees the same
    observations as in `own`; the union's fixtures that its layout lacks are parked out of
    reach and left out of the observation.

    Raises:
      SceneError: the task's objects or fixtures do not fit the bucket, or a predicate names
        something unknown.
    """
    cats = load_categories()
    layout = layout or get_layout(task.layout)
    objs = task_objects(task, layout)
    where = f"task {task.suite}/{task.name} (layout {task.layout})"
    slot_of = slot_assignment(scene, task, layout)
    own = scene.key if own is None else own
    layout_fixtures = {n for n, _ in task_fixtures(task, layout)}
    for key, role in ((scene.key, "bucket"), (own, "own bucket")):
        lacking = sorted(layout_fixtures - {n for n, _ in key.fixtures})
        if lacking:
            raise SceneError(
                f"{where}: fixtures {lacking} are not in the {role} {key.name}; use "
                "bucket_key(task), or a union_key of buckets that includes it"
            )
    fixture_present = np.array([n in layout_fixtures for n in scene.fixture_names], bool)
    own_slot = _assign_slots(own, task, layout)
    cat_of = dict(objs)
    S = scene.num_slots
    present = np.zeros(S, bool)
    size = np.zeros((S, 3), np.float32)
    rgb = np.zeros((S, 3), np.float32)
    shape = np.zeros((S, 4), np.float32)
    for t_idx, tpl in enumerate(scene.slot_templates):  # absent slots keep a nominal geometry
        size[t_idx] = proxy_size(_bucket_categories(scene.key)[tpl])
    for name, s in slot_of.items():
        c = cats[cat_of[name]]
        present[s] = True
        size[s] = proxy_size(cat_of[name])
        rgb[s] = c.rgb
        shape[s, templates.SHAPE_OF_TEMPLATE[scene.slot_templates[s]]] = 1.0

    # regions: the fixtures' own (static) then the layout's table regions
    fixture_index = {n: k for k, n in enumerate(scene.fixture_names)}
    regions: list[templates.Region] = list(scene.fixed_regions)
    # a fixture's own regions are placement *sites* (LIBERO places objects at their centre):
    # objects start within FIXTURE_SITE_JITTER of the centre, so they never overhang a drawer front
    j = FIXTURE_SITE_JITTER
    boxes: list[tuple[float, float, float, float]] = [
        (r.center[0] - j, r.center[1] - j, r.center[0] + j, r.center[1] + j) for r in regions
    ]
    fixture_pos = np.zeros((len(scene.fixture_names), 3), np.float32)
    fixture_yaw = np.zeros(len(scene.fixture_names), np.float32)
    for reg in layout.regions:
        rname = reg.name
        if reg.target not in _WORKSPACES or not reg.ranges:
            continue
        (x0, y0, x1, y1) = reg.ranges[0]
        regions.append(
            templates.Region(
                rname,
                "world",
                ((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
                ((x1 - x0) / 2 + 0.02, (y1 - y0) / 2 + 0.02, 0.03),
            )
        )
        boxes.append((x0, y0, x1, y1))
    # object slots as regions ("basket_1_contain_region")
    for name, s in slot_of.items():
        if scene.slot_templates[s] == "basket":
            sx, sy, sz = size[s]
            regions.append(
                templates.Region(
                    f"{name}_contain_region",
                    f"slot{s}",
                    (0, 0, 0),
                    (sx / 2 - 0.01, sy / 2 - 0.01, sz / 2),
                )
            )
            boxes.append((0, 0, 0, 0))
    if len(regions) > MAX_REGIONS:
        raise SceneError(f"{where}: {len(regions)} regions > MAX_REGIONS={MAX_REGIONS}")

    def body_id(n):
        return 0 if n == "world" else mujoco.mj_name2id(scene.mj_model, mujoco.mjtObj.mjOBJ_BODY, n)

    # init placements
    place_region = np.zeros(S, np.int32)
    place_support = -np.ones(S, np.int32)
    place_yaw = np.zeros((S, 2), np.float32)
    art_init = np.zeros(len(scene.art_names), np.float32)
    for pred in task_init(task, layout):
        op, args = pred[0], pred[1:]
        if op in ("open", "turnon"):
            if args[0] in scene.art_names:
                art_init[scene.art_names.index(args[0])] = 1.0
            continue
        if op not in ("on", "in") or len(args) != 2:
            continue
        subj, target = args
        if subj in fixture_index:
            (x0, y0, x1, y1) = layout.region(target).ranges[0]
            fixture_pos[fixture_index[subj]] = ((x0 + x1) / 2, (y0 + y1) / 2, 0.0)
            yaw = layout.region(target).yaw_rotation
            fixture_yaw[fixture_index[subj]] = 0.0 if yaw is None else (yaw[0] + yaw[1]) / 2
            continue
        if subj not in slot_of:
            raise SceneError(f"{where}: :init places {subj!r}, which is not an object of the scene")
        s = slot_of[subj]
        if target in slot_of:
            place_support[s] = slot_of[target]
        else:
            place_region[s] = _region_index(regions, target, f"{where} :init {pred}")
            reg = next((r for r in layout.regions if r.name == target), None)
            if reg is not None and reg.yaw_rotation is not None:
                place_yaw[s] = reg.yaw_rotation
    for k in np.nonzero(~fixture_present)[0]:  # a union's fixtures this layout lacks
        fixture_pos[k] = (PARK_XY[0] + FIXTURE_PARK_STEP * k, -PARK_XY[1], 0.0)
    depth = np.zeros(S, np.int32)
    for _ in range(3):
        for s in range(S):
            if place_support[s] >= 0:
                depth[s] = depth[place_support[s]] + 1

    # goals
    def encode(preds):
        op = np.zeros(MAX_PREDICATES, np.int32)
        subj = -np.ones(MAX_PREDICATES, np.int32)
        t_slot = -np.ones(MAX_PREDICATES, np.int32)
        t_reg = -np.ones(MAX_PREDICATES, np.int32)
        if len(preds) > MAX_PREDICATES:
            raise SceneError(f"{where}: {len(preds)} predicates > MAX_PREDICATES")
        for k, p in enumerate(preds):
            op[k] = OPS.index(p.op)
            if p.op in ("on", "in"):
                subj[k] = slot_of[p.args[0]]
                if p.args[1] in slot_of:
                    t_slot[k] = slot_of[p.args[1]]
                else:
                    t_reg[k] = _region_index(regions, p.args[1], f"{where} goal {p}")
            else:
                name = p.args[0]
                if name not in scene.art_names:
                    raise SceneError(
                        f"{where}: predicate {p} names no articulation; known: {scene.art_names}"
                    )
                subj[k] = scene.art_names.index(name)
        return op, subj, t_slot, t_reg

    enc = [encode(task.faithful), encode(task.biased)]

    def target_index(name):
        if name in slot_of:
            return slot_of[name]
        if name in scene.art_names:
            return S + scene.art_names.index(name)
        if name in fixture_index:
            return S + len(scene.art_names) + fixture_index[name]
        raise SceneError(f"{where}: grounding target {name!r} is not in the scene")

    targets = -np.ones((2, MAX_TARGETS), np.int32)
    for row, names in enumerate((task.faithful_targets, task.biased_targets)):
        for k, n in enumerate(names[:MAX_TARGETS]):
            targets[row, k] = target_index(n)

    # per-task model arrays
    m = scene.mj_model
    geom_size = m.geom_size.copy()
    geom_pos = m.geom_pos.copy()
    body_mass = m.body_mass.copy()
    body_inertia = m.body_inertia.copy()
    body_pos = m.body_pos.copy()
    body_quat = m.body_quat.copy()
    for s, tpl in enumerate(scene.slot_templates):
        name = next((n for n, v in slot_of.items() if v == s), None)
        handle = templates.HANDLES.get(cat_of[name]) if name else None
        for g, (_, half, pos) in zip(
            scene.slot_geoms[s], templates.object_geoms(tpl, size[s], handle), strict=True
        ):
            geom_size[g] = half
            geom_pos[g] = pos
        mass = float(cats[cat_of[name]].mass) if name else 0.1
        body_mass[scene.slot_body[s]] = mass
        body_inertia[scene.slot_body[s]] = _box_inertia(mass, size[s])
    for k, b in enumerate(scene.fixture_body):
        body_pos[b] = fixture_pos[k]
        body_quat[b] = (np.cos(fixture_yaw[k] / 2), 0.0, 0.0, np.sin(fixture_yaw[k] / 2))
    geom_rbound = np.where(
        m.geom_type == mujoco.mjtGeom.mjGEOM_BOX, np.linalg.norm(geom_size, axis=1), m.geom_rbound
    )
    geom_aabb = m.geom_aabb.copy()
    box = m.geom_type == mujoco.mjtGeom.mjGEOM_BOX
    geom_aabb[box, 3:] = geom_size[box]

    slot_draw = np.arange(S, dtype=np.int32)
    for name, s in slot_of.items():
        slot_draw[s] = own_slot[name]
    token_src = np.arange(NUM_TOKENS, dtype=np.int32)
    if own != scene.key:  # own's positions; its empty slots and the padding read the zero token
        token_src[:] = S + len(scene.fixture_names)
        for name, s in slot_of.items():
            token_src[own_slot[name]] = s
        for k, (fname, _) in enumerate(own.fixtures):
            token_src[num_tokens(own) - len(own.fixtures) + k] = S + fixture_index[fname]

    R = MAX_REGIONS
    region_body = np.zeros(R, np.int32)
    region_center = np.zeros((R, 3), np.float32)
    region_half = np.zeros((R, 3), np.float32)
    region_xy_box = np.zeros((R, 4), np.float32)
    for i, r in enumerate(regions):
        region_body[i] = body_id(r.body)
        region_center[i] = r.center
        region_half[i] = r.half
        region_xy_box[i] = boxes[i]
    return TaskParams(
        present=present,
        slot_draw=slot_draw,
        token_src=token_src,
        size=size,
        rgb=rgb,
        shape=shape,
        place_region=place_region,
        place_support=place_support,
        place_yaw=place_yaw,
        place_depth=depth,
        region_body=region_body,
        region_center=region_center,
        region_half=region_half,
        region_xy_box=region_xy_box,
        fixture_pos=fixture_pos,
        fixture_present=fixture_present,
        art_init=art_init,
        pred_op=np.stack([e[0] for e in enc]),
        pred_subj=np.stack([e[1] for e in enc]),
        pred_target_slot=np.stack([e[2] for e in enc]),
        pred_target_region=np.stack([e[3] for e in enc]),
        targets=targets,
        geom_size=geom_size.astype(np.float32),
        geom_pos=geom_pos.astype(np.float32),
        geom_rbound=geom_rbound.astype(np.float32),
        geom_aabb=geom_aabb.astype(np.float32),
        body_mass=body_mass.astype(np.float32),
        body_inertia=body_inertia.astype(np.float32),
        body_pos=body_pos.astype(np.float32),
        body_quat=body_quat.astype(np.float32),
        task_id=np.int32(task_id),
    )


def stack_params(params: Sequence[TaskParams]) -> TaskParams:
    """Stacks per-task params on a leading task axis (device arrays)."""
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *params)


def task_model(scene: Scene, task: TaskParams) -> mjx.Model:
    """The bucket's device model with this task's traced geometry and masses."""
    return scene.mjx_model.replace(
        geom_size=task.geom_size,
        geom_pos=task.geom_pos,
        geom_rbound=task.geom_rbound,
        geom_aabb=task.geom_aabb,
        body_mass=task.body_mass,
        body_inertia=task.body_inertia,
        body_pos=task.body_pos,
        body_quat=task.body_quat,
    )
