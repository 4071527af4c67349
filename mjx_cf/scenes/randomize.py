"""Randomized layouts for pretraining data: random object subsets, placements and targets.

In these scenes only the instruction says what to do (the target is drawn independently of the
scene), so a policy trained on them must ground language. They reuse a LIBERO layout's fixtures
(and so its compiled bucket, when the slot counts fit) and place objects in distinct cells of a
grid on the table, or on a fixture's top, so placements cannot overlap (no rejection loop).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_cf.scenes.bddl import Instance, Region
from mjx_cf.scenes.compile import BucketKey, _template_of, build_scene, proxy_size
from mjx_cf.scenes.layouts import Layout, get_layout, load_categories
from mjx_cf.scenes.registry import Predicate, TaskSpec

CELL = 0.14  # grid spacing, metres (> the largest proxy footprint among graspables + a margin)
CELL_JITTER = 0.012
GRID_X = (-0.26, 0.16)
GRID_Y = (-0.12, 0.36)
MAX_GRASP_WIDTH = 0.072  # the gripper opens 8 cm; leave room
TEMPLATES = (
    "Pick up the {s} and place it {p} the {d}",
    "put the {s} {p} the {d}",
    "place the {s} {p} the {d}",
)


@dataclasses.dataclass(frozen=True)
class RandomConfig:
    """Knobs of the randomized family."""

    base_layout: str = "libero_spatial/0"  # fixtures and their placements come from here
    include_ood: bool = True  # real VLAs saw broad object sets in pretraining
    p_absent: float = 0.2  # chance that a non-essential slot is left empty
    p_on_fixture: float = 0.2  # chance that an object starts on a fixture top
    categories_exclude: tuple[str, ...] = ()
    # chance that the task operates one of the base layout's articulations instead of a
    # pick-and-place (open / close a drawer or door, turn a stove on / off; the articulation
    # starts in the other state); 0 = pick-and-place only, as every corpus before 2026-12-18
    p_articulated: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.p_articulated <= 1.0:
            raise ValueError(
                f"randomize.p_articulated is a probability in [0, 1], got {self.p_articulated}"
            )


def _pools(cfg: RandomConfig) -> dict[str, list[str]]:
    cats = load_categories()
    pools: dict[str, list[str]] = {}
    for name, c in cats.items():
        if c.kind != "object" or name in cfg.categories_exclude or (c.ood and not cfg.include_ood):
            continue
        tpl = _template_of(name)
        size = proxy_size(name)
        if tpl == "solid" and (min(size[0], size[1]) > MAX_GRASP_WIDTH or size[2] > 0.16):
            continue  # not graspable by this gripper
        if tpl == "flat" and max(size[0], size[1]) > 0.2:
            continue  # a frying pan does not fit the grid
        pools.setdefault(tpl, []).append(name)
    return pools


def _fixture_footprints(base: Layout) -> list[tuple[float, float, float, float]]:
    cats = load_categories()
    out = []
    for atom in base.init:
        if atom[0] == "on" and atom[1] in {f.name for f in base.fixtures}:
            cat = base.category_of(atom[1])
            if cats[cat].template == "table":
                continue
            (x0, y0, x1, y1) = base.region(atom[2]).ranges[0]
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            sx, sy = cats[cat].size[:2]
            out.append((cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2))
    return out


def _cells(base: Layout) -> list[tuple[float, float]]:
    xs = np.arange(GRID_X[0], GRID_X[1] + 1e-9, CELL)
    ys = np.arange(GRID_Y[0], GRID_Y[1] + 1e-9, CELL)
    feet = _fixture_footprints(base)
    out = []
    for x in xs:
        for y in ys:
            h = CELL / 2
            if any(x + h > a and x - h < c and y + h > b and y - h < d for a, b, c, d in feet):
                continue
            out.append((float(x), float(y)))
    return out


def _words(category: str) -> str:
    return load_categories()[category].words[0]


def random_task(
    key: BucketKey,
    rng: np.random.Generator,
    index: int,
    cfg: RandomConfig = RandomConfig(),
    base_layout: str | None = None,
) -> tuple[TaskSpec, Layout]:
    """One random task whose objects fit bucket `key` (a TaskSpec and its synthetic Layout).

    Args:
      key: the bucket whose slots the objects must fit (per-template counts are upper bounds).
      rng: numpy Generator (host-side; the task's initial states are then drawn on device).
      index: becomes the task's name and layout id (``random/<index>``).
      cfg: the family's knobs.
      base_layout: the layout whose fixtures are reused (default `cfg.base_layout`).
    """
    base = get_layout(base_layout or cfg.base_layout)
    pools = _pools(cfg)
    fixture_names = [f.name for f in base.fixtures]
    regions = [
        r for r in base.regions if r.name in {a[2] for a in base.init if a[1] in fixture_names}
    ]
    # objects: per template, up to the bucket's count
    objects: list[Instance] = []
    used: dict[str, int] = {}
    for tpl, n in key.slots:
        if tpl not in pools:
            continue
        for _ in range(n):
            cat = str(rng.choice(pools[tpl]))
            used[cat] = used.get(cat, 0) + 1
            objects.append(Instance(f"{cat}_{used[cat]}", cat))
    scene = build_scene(key)
    fixture_tops = [
        r.name for r in scene.fixed_regions if r.name.endswith(("_top_side", "_cook_region"))
    ]
    operate = None  # (op, articulation) of an articulated task
    dest = None
    if cfg.p_articulated > 0 and scene.art_names and rng.random() < cfg.p_articulated:
        art = scene.art_names[rng.integers(len(scene.art_names))]
        on_off = ("turnon", "turnoff") if _art_kind(art) == "knob" else ("open", "close")
        operate = (on_off[rng.integers(2)], art)
        keep: set[str] = set()
    else:
        graspable = [o for o in objects if _template_of(o.category) in ("solid", "open_container")]
        receptacles = [
            o for o in objects if _template_of(o.category) in ("flat", "open_container", "basket")
        ]
        subject = graspable[rng.integers(len(graspable))]
        dests = [o.name for o in receptacles if o.category != subject.category] + fixture_tops
        if not dests:
            raise ValueError(
                f"bucket {key.name} of {base.id} has no receptacle for a pick-and-place task; "
                "choose a base layout with a plate, bowl, basket or a fixture top"
            )
        dest = dests[rng.integers(len(dests))]
        into = any(o.name == dest and _template_of(o.category) == "basket" for o in objects)
        keep = {subject.name, dest}
    objects = [o for o in objects if o.name in keep or rng.random() >= cfg.p_absent]
    # placements: distinct grid cells; some objects on a free fixture top
    cells = _cells(base)
    if len(cells) < len(objects):
        raise ValueError(
            f"{base.id} leaves {len(cells)} free table cells for {len(objects)} objects; "
            "choose a base layout with fewer fixtures or a bucket with fewer slots"
        )
    order = rng.permutation(len(cells))
    init = [a for a in base.init if a[1] in fixture_names]
    free_tops = [r for r in fixture_tops if r != dest]
    support_of: dict[str, str] = {}
    for k, o in enumerate(objects):
        if free_tops and rng.random() < cfg.p_on_fixture:
            top = free_tops.pop(rng.integers(len(free_tops)))
            init.append(("on", o.name, top))
            support_of[o.name] = top
            continue
        cx, cy = cells[order[k]]
        rname = f"main_table_cell_{k}"
        j = CELL_JITTER
        regions.append(Region(rname, "main_table", ((cx - j, cy - j, cx + j, cy + j),)))
        init.append(("on", o.name, rname))
        support_of[o.name] = (cx, cy)
    if operate is not None:
        op, art = operate
        if op in ("close", "turnoff"):  # the articulation starts open / on
            init.append(("open" if op == "close" else "turnon", art))
        instruction = _operate_words(op, art)
        goal = (Predicate(op, (art,)),)
        owner = scene.fixture_names[scene.art_fixture[scene.art_names.index(art)]]
    else:
        subj_phrase = _describe(subject, objects, support_of)
        if subj_phrase is None:  # identical twins and no true phrase: remove the twins
            objects = [
                o for o in objects if o.category != subject.category or o.name == subject.name
            ]
            init = [a for a in init if a[1] in fixture_names or a[1] in {o.name for o in objects}]
            subj_phrase = _words(subject.category)
        dest_phrase = _dest_words(dest, objects)
        template = TEMPLATES[rng.integers(len(TEMPLATES))]
        instruction = template.format(
            s=subj_phrase, p="in" if into else "on", d=dest_phrase
        ).lower()
        goal = (Predicate("in" if into else "on", (subject.name, dest)),)
        owner = subject.name
    lid = f"random/{index}"
    layout = Layout(
        id=lid,
        suite="random",
        task_id=index,
        name=f"random_{index}",
        language=instruction,
        bddl_language=instruction,
        fixtures=base.fixtures,
        objects=tuple(objects),
        regions=tuple(regions),
        init=tuple(init),
        goal=tuple((p.op, *p.args) for p in goal),
        obj_of_interest=(owner,),
    )
    task = TaskSpec(
        suite="random",
        name=f"random_{index}",
        index=index,
        layout=lid,
        instruction=instruction,
        faithful=goal,
        biased=goal,
        faithful_targets=(owner,),
        biased_targets=(owner,),
        max_steps=220,
    )
    return task, layout


def _art_kind(art: str) -> str:
    """'drawer' (a cabinet's ``<cabinet>_<n>_<level>_region``), 'knob' (a stove) or 'door'."""
    if art.endswith("_region"):
        return "drawer"
    return "knob" if "stove" in art else "door"


def _operate_words(op: str, art: str) -> str:
    """LIBERO's phrasing: "open the top drawer of the cabinet", "turn on the stove"."""
    kind = _art_kind(art)
    if kind == "knob":
        return f"turn {'on' if op == 'turnon' else 'off'} the stove"
    if kind == "drawer":
        level = art.rsplit("_", 2)[-2]
        return f"{op} the {level} drawer of the cabinet"
    return f"{op} the {art.rsplit('_', 1)[0].replace('_', ' ')}"


def _dest_words(dest: str, objects: list[Instance]) -> str:
    for o in objects:
        if o.name == dest:
            return _words(o.category)
    # fixture regions: "<fixture>_<n>_<local>"
    if "stove" in dest:
        return "stove"
    if "cabinet" in dest:
        return "cabinet"
    return dest.replace("_", " ")


def _describe(subject: Instance, objects: list[Instance], support_of: dict) -> str | None:
    """The subject's name, with a true spatial phrase when another object shares its category."""
    name = _words(subject.category)
    twins = [o for o in objects if o.category == subject.category and o.name != subject.name]
    if not twins:
        return name
    sup = support_of[subject.name]
    if isinstance(sup, str):
        return f"{name} on the {'stove' if 'stove' in sup else 'cabinet'}"
    others = [
        o
        for o in objects
        if o.category != subject.category and not isinstance(support_of[o.name], str)
    ]
    if not others:
        return None
    dist = [
        np.hypot(support_of[o.name][0] - sup[0], support_of[o.name][1] - sup[1]) for o in others
    ]
    nearest = others[int(np.argmin(dist))]
    # the phrase must single the subject out: it is true only if no twin is nearer to that object
    d_subj = min(dist)
    for t in twins:
        ts = support_of[t.name]
        if (
            not isinstance(ts, str)
            and np.hypot(support_of[nearest.name][0] - ts[0], support_of[nearest.name][1] - ts[1])
            <= d_subj
        ):
            return None  # no true phrase singles it out
    return f"{name} next to the {_words(nearest.category)}"
