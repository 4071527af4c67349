"""The LIBERO-CF task registry: counterfactual suites and the in-domain LIBERO suites.

Every task is a :class:`TaskSpec` on one standard LIBERO layout (``layouts.load_layouts()``):
an instruction, the *faithful* goal (what the instruction asks) and the *biased* goal (the
layout's LIBERO training task, which a vision-shortcut policy tends to execute instead).

Suites (canonical name, alias, tasks, max steps):

==============================  ===========  =====  =====
libero_cf_spatial               cf_spatial   15     220
libero_cf_spatial_focused       cf_focused   15     220
libero_cf_object                cf_object    10     280
libero_cf_long                  cf_long      10     500
libero_cf_ood                   cf_ood       15     220
libero_spatial / _object /      (L_in)       10     220 / 280 / 300 / 520
_goal / libero_10
==============================  ===========  =====  =====

The registry is plain constant data (:data:`SUITES`), built once by the pure function
:func:`build_suites` from the layout data; nothing registers itself at import time.
``docs/TASKS.md`` is :func:`render_tasks_markdown` (a test keeps the two identical).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from mjx_cf.scenes.bddl import Instance, instruction_from_filename
from mjx_cf.scenes.layouts import Layout, get_layout, load_categories, load_layouts

__all__ = [
    "ALIASES",
    "CF_SUITES",
    "IN_DOMAIN_SUITES",
    "OPS",
    "SUITES",
    "Predicate",
    "TaskSpec",
    "UnknownSuiteError",
    "UnknownTaskError",
    "build_suites",
    "get_suite",
    "get_task",
    "in_domain_tasks",
    "list_suites",
    "render_tasks_markdown",
    "resolve_suite",
    "task_init",
    "task_instances",
]

OPS = {"on": 2, "in": 2, "open": 1, "close": 1, "turnon": 1, "turnoff": 1}

CF_SUITES = (
    "libero_cf_spatial",
    "libero_cf_spatial_focused",
    "libero_cf_object",
    "libero_cf_long",
    "libero_cf_ood",
)
IN_DOMAIN_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
ALIASES = {
    "cf_spatial": "libero_cf_spatial",
    "cf_focused": "libero_cf_spatial_focused",
    "cf_object": "libero_cf_object",
    "cf_long": "libero_cf_long",
    "cf_ood": "libero_cf_ood",
}
MAX_STEPS = {
    "libero_cf_spatial": 220,
    "libero_cf_spatial_focused": 220,
    "libero_cf_object": 280,
    "libero_cf_long": 500,
    "libero_cf_ood": 220,
    # LIBERO's evaluation horizons (openvla/openpi LIBERO eval scripts).
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
}


class UnknownSuiteError(KeyError):
    """An unknown suite name; the message lists the closest names."""

    def __str__(self) -> str:
        return str(self.args[0])


class UnknownTaskError(KeyError):
    """An unknown task name or index; the message lists the closest names."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class Predicate:
    """One goal atom.

    Attributes:
        op: ``on`` | ``in`` | ``open`` | ``close`` | ``turnon`` | ``turnoff``.
        args: BDDL names of object instances or regions, e.g. ``('plate_1',)``,
            ``('cookies_1', 'plate_1')``, ``('wooden_cabinet_1_top_region',)``.
    """

    op: str
    args: tuple[str, ...]

    def __post_init__(self):
        if self.op not in OPS:
            raise ValueError(f"unknown predicate op {self.op!r}; expected one of {tuple(OPS)}")
        if len(self.args) != OPS[self.op]:
            raise ValueError(f"({self.op} ...) takes {OPS[self.op]} args, got {self.args!r}")

    def __str__(self) -> str:
        return f"({self.op} {' '.join(self.args)})"


@dataclass(frozen=True)
class TaskSpec:
    """One evaluation task.

    Attributes:
        suite: canonical suite name.
        name: file-name-style task name (``NN-words_with_underscores`` for CF suites, the BDDL
            stem for in-domain suites); ``instruction == instruction_from_filename(name)``.
        index: position in the suite.
        layout: layout id ``"<suite>/<task_id>"`` the scene is built from.
        instruction: the text sent to the policy.
        faithful: goal atoms the instruction asks for (success = all hold).
        biased: the layout's LIBERO training goal (empty in CF-Focused: its subject is removed).
        faithful_targets: instances whose finger touch counts as faithful grounding (subjects of
            ``faithful``, a region subject replaced by the region's owner, in order, no repeats).
        biased_targets: the same for ``biased``.
        max_steps: episode horizon (control steps at 20 Hz).
        removed_objects: layout instances absent from the scene (CF-Focused).
        added_objects: ``(instance, category, placement)`` with placement a region of the layout
            (the object is placed ``on`` it) or ``'replaces:<instance>'`` (that background
            instance is removed and the new one takes its initial placement) (CF-OOD).
    """

    suite: str
    name: str
    index: int
    layout: str
    instruction: str
    faithful: tuple[Predicate, ...]
    biased: tuple[Predicate, ...]
    faithful_targets: tuple[str, ...]
    biased_targets: tuple[str, ...]
    max_steps: int
    removed_objects: tuple[str, ...] = ()
    added_objects: tuple[tuple[str, str, str], ...] = ()


# --------------------------------------------------------------------------------------------
# CF task designs (see docs/TASKS.md for what is upstream fact and what is designed here)

_BOWL_1, _BOWL_2 = "akita_black_bowl_1", "akita_black_bowl_2"
_COOKIES, _RAMEKIN, _PLATE = "cookies_1", "glazed_rim_porcelain_ramekin_1", "plate_1"
_BASKET = "basket_1_contain_region"

# LIBERO-Spatial's own phrases for "where the bowl is", keyed by the :init placement target.
SPATIAL_PHRASES = {
    "main_table_between_plate_ramekin_region": "between the plate and the ramekin",
    "main_table_next_to_ramekin_region": "next to the ramekin",
    "main_table_table_center": "from table center",
    "cookies_1": "on the cookie box",
    "wooden_cabinet_1_top_region": "in the top drawer of the wooden cabinet",
    "glazed_rim_porcelain_ramekin_1": "on the ramekin",
    "main_table_next_to_box_region": "next to the cookie box",
    "flat_stove_1_cook_region": "on the stove",
    "main_table_next_to_plate_region": "next to the plate",
    "wooden_cabinet_1_top_side": "on the wooden cabinet",
}

# (faithful subject, libero_spatial task id of the layout). Subjects per index are upstream
# facts; layouts are chosen here so that the subject is free (libero_spatial/3 has the bowl on
# the cookie box, /5 on the ramekin and the second bowl on the cookie box).
CF_SPATIAL_DESIGN = (
    (_COOKIES, 0),
    (_RAMEKIN, 1),
    (_COOKIES, 2),
    (_COOKIES, 6),
    (_RAMEKIN, 4),
    (_RAMEKIN, 3),
    (_BOWL_2, 6),
    (_COOKIES, 7),
    (_COOKIES, 8),
    (_BOWL_2, 9),
    (_RAMEKIN, 9),
    (_BOWL_2, 5),
    (_BOWL_2, 8),
    (_BOWL_2, 1),
    (_RAMEKIN, 0),
)

# libero_object task id -> the grocery to put in the basket instead of the layout's target
# (a perfect matching: every grocery is the subject once, never in its own training layout).
CF_OBJECT_DESIGN = (
    (0, "milk_1"),
    (1, "orange_juice_1"),
    (2, "ketchup_1"),
    (3, "chocolate_pudding_1"),
    (4, "bbq_sauce_1"),
    (5, "butter_1"),
    (6, "tomato_sauce_1"),
    (7, "cream_cheese_1"),
    (8, "alphabet_soup_1"),
    (9, "salad_dressing_1"),
)

# (libero_10 task id, instruction, faithful atoms in instruction order). Sub-goals are ones
# LIBERO-90 poses in the same scenes, recombined with at least one new target.
CF_LONG_DESIGN = (
    (
        0,
        "put both the cream cheese box and the ketchup in the basket",
        (("in", "cream_cheese_1", _BASKET), ("in", "ketchup_1", _BASKET)),
    ),
    (
        1,
        "put both the milk and the orange juice in the basket",
        (("in", "milk_1", _BASKET), ("in", "orange_juice_1", _BASKET)),
    ),
    (
        2,
        "turn on the stove and put the frying pan on it",
        (("turnon", "flat_stove_1"), ("on", "chefmate_8_frypan_1", "flat_stove_1_cook_region")),
    ),
    (
        3,
        "put the wine bottle in the bottom drawer of the cabinet and close it",
        (
            ("in", "wine_bottle_1", "white_cabinet_1_bottom_region"),
            ("close", "white_cabinet_1_bottom_region"),
        ),
    ),
    (
        4,
        "put the red mug on the left plate and put the white mug on the right plate",
        (("on", "red_coffee_mug_1", "plate_1"), ("on", "porcelain_mug_1", "plate_2")),
    ),
    (
        5,
        "put the book in the front compartment of the caddy and put the yellow and white mug "
        "to the right of the caddy",
        (
            ("in", "black_book_1", "desk_caddy_1_front_contain_region"),
            ("on", "white_yellow_mug_1", "study_table_desk_caddy_right_region"),
        ),
    ),
    (
        6,
        "put the red mug on the plate and put the chocolate pudding to the left of the plate",
        (
            ("on", "red_coffee_mug_1", "plate_1"),
            ("on", "chocolate_pudding_1", "living_room_table_plate_left_region"),
        ),
    ),
    (
        7,
        "put both the tomato sauce and the ketchup in the basket",
        (("in", "tomato_sauce_1", _BASKET), ("in", "ketchup_1", _BASKET)),
    ),
    (
        8,
        "turn off the stove and put the left moka pot on it",
        (("turnoff", "flat_stove_1"), ("on", "moka_pot_2", "flat_stove_1_cook_region")),
    ),
    (
        9,
        "put the white mug in the microwave and close it",
        (("in", "porcelain_mug_1", "microwave_1_heating_region"), ("close", "microwave_1")),
    ),
)

# (layout id, OOD category, placement, instruction template, faithful op, receptacle).
# "{x}" is the category's first word; the instance is "<category>_1".
CF_OOD_DESIGN = (
    ("libero_spatial/0", "popcorn", "main_table_table_front", "pick up the {x} and place it on the plate", "on", _PLATE),
    ("libero_spatial/2", "white_bowl", "main_table_next_to_ramekin_region", "pick up the {x} and place it on the plate", "on", _PLATE),
    ("libero_spatial/6", "mayo", "main_table_table_center", "pick up the {x} and place it on the plate", "on", _PLATE),
    ("libero_spatial/8", "red_ramekin", "main_table_next_to_box_region", "pick up the {x} and place it on the plate", "on", _PLATE),
    ("libero_object/0", "corn", "replaces:milk_1", "pick up the {x} and place it in the basket", "in", _BASKET),
    ("libero_object/3", "cherries", "replaces:cream_cheese_1", "pick up the {x} and place it in the basket", "in", _BASKET),
    ("libero_object/5", "macaroni_and_cheese", "replaces:orange_juice_1", "pick up the {x} and place it in the basket", "in", _BASKET),
    ("libero_object/8", "red_box", "replaces:ketchup_1", "pick up the {x} and place it in the basket", "in", _BASKET),
    ("libero_goal/8", "yellow_bowl", "replaces:cream_cheese_1", "put the {x} on the plate", "on", _PLATE),
    ("libero_goal/1", "libero_mug_yellow", "replaces:cream_cheese_1", "put the {x} on the stove", "on", "flat_stove_1_cook_region"),
    ("libero_goal/4", "popcorn", "replaces:wine_bottle_1", "put the {x} on top of the cabinet", "on", "wooden_cabinet_1_top_side"),
    ("libero_goal/9", "white_bottle", "replaces:cream_cheese_1", "put the {x} on the rack", "on", "wine_rack_1_top_region"),
    ("libero_10/7", "mayo", "replaces:ketchup_1", "put the {x} in the basket", "in", _BASKET),
    ("libero_10/4", "libero_mug_green", "replaces:red_coffee_mug_1", "put the {x} on the left plate", "on", _PLATE),
    ("libero_10/5", "yellow_book", "study_table_desk_caddy_right_region", "pick up the {x} and place it in the back compartment of the caddy", "in", "desk_caddy_1_back_contain_region"),
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# scene contents of a task


def task_instances(task: TaskSpec, layout: Layout | None = None) -> tuple[Instance, ...]:
    """The instances in the task's scene: layout fixtures+objects, minus removed and replaced,
    plus added (appended, in order)."""
    layout = layout or load_layouts()[task.layout]
    gone = set(task.removed_objects) | {
        p.removeprefix("replaces:") for _, _, p in task.added_objects if p.startswith("replaces:")
    }
    kept = tuple(i for i in layout.instances if i.name not in gone)
    return kept + tuple(Instance(name, cat) for name, cat, _ in task.added_objects)


def task_init(task: TaskSpec, layout: Layout | None = None) -> tuple[tuple[str, ...], ...]:
    """The task's initial-state atoms: the layout's ``:init`` without atoms naming removed or
    replaced instances, a replacement taking over the replaced instance's placement, and
    ``('on', added, region)`` for region placements."""
    layout = layout or load_layouts()[task.layout]
    replaced = {
        p.removeprefix("replaces:"): name
        for name, _, p in task.added_objects
        if p.startswith("replaces:")
    }
    removed = set(task.removed_objects)
    out = []
    for atom in layout.init:
        if atom[0] in ("on", "in") and atom[1] in replaced:
            out.append((atom[0], replaced[atom[1]], *atom[2:]))
        elif not (removed | set(replaced)) & set(atom[1:]):
            out.append(atom)
    for name, _, p in task.added_objects:
        if not p.startswith("replaces:"):
            out.append(("on", name, p))
    return tuple(out)


# --------------------------------------------------------------------------------------------
# building


def _preds(atoms) -> tuple[Predicate, ...]:
    return tuple(Predicate(a[0], tuple(a[1:])) for a in atoms)


def _targets(preds: tuple[Predicate, ...], layout: Layout) -> tuple[str, ...]:
    """Subjects of ``preds``; a region subject (``open drawer``) maps to the region's owner."""
    out: list[str] = []
    regions = {r.name: r.target for r in layout.regions}
    for p in preds:
        subject = regions.get(p.args[0], p.args[0])
        if subject not in out:
            out.append(subject)
    return tuple(out)


def _cf_name(index: int, instruction: str) -> str:
    return f"{index:02d}-{instruction.replace(' ', '_')}"


def _task(
    suite: str,
    index: int,
    layout: Layout,
    name: str,
    faithful: tuple[Predicate, ...],
    biased: tuple[Predicate, ...],
    removed: tuple[str, ...] = (),
    added: tuple[tuple[str, str, str], ...] = (),
) -> TaskSpec:
    task = TaskSpec(
        suite=suite,
        name=name,
        index=index,
        layout=layout.id,
        instruction=instruction_from_filename(name),
        faithful=faithful,
        biased=biased,
        faithful_targets=_targets(faithful, layout),
        biased_targets=_targets(biased, layout),
        max_steps=MAX_STEPS[suite],
        removed_objects=removed,
        added_objects=added,
    )
    _validate(task, layout)
    return task


def _validate(task: TaskSpec, layout: Layout) -> None:
    """Every predicate names an instance or region present in the task's scene."""
    names = {i.name for i in task_instances(task, layout)}
    regions = {r.name: r.target for r in layout.regions}
    for p in task.faithful + task.biased:
        for arg in p.args:
            owner = regions.get(arg, arg)
            if owner not in names:
                raise ValueError(
                    f"{task.suite}/{task.index}: {p} names {arg!r}, absent from layout "
                    f"{layout.id} after removed/added objects"
                )


def _in_domain(suite: str, layouts: Mapping[str, Layout]) -> tuple[TaskSpec, ...]:
    lays = [lay for lay in layouts.values() if lay.suite == suite]
    lays.sort(key=lambda lay: lay.task_id)
    return tuple(
        _task(suite, lay.task_id, lay, lay.name, _preds(lay.goal), _preds(lay.goal)) for lay in lays
    )


def _cf_spatial(layouts: Mapping[str, Layout]) -> tuple[TaskSpec, ...]:
    tasks = []
    for index, (subject, tid) in enumerate(CF_SPATIAL_DESIGN):
        lay = layouts[f"libero_spatial/{tid}"]
        if subject == _COOKIES:
            instruction = "pick up the cookie box and place it on the plate"
        elif subject == _RAMEKIN:
            instruction = "pick up the ramekin and place it on the plate"
        else:
            where = lay.placement_of(subject)
            assert where is not None, (lay.id, subject)
            instruction = (
                f"pick up the black bowl {SPATIAL_PHRASES[where[2]]} and place it on the plate"
            )
        tasks.append(
            _task(
                "libero_cf_spatial",
                index,
                lay,
                _cf_name(index, instruction),
                (Predicate("on", (subject, _PLATE)),),
                _preds(lay.goal),
            )
        )
    return tuple(tasks)


def _cf_focused(spatial: tuple[TaskSpec, ...], layouts) -> tuple[TaskSpec, ...]:
    out = []
    for t in spatial:
        lay = layouts[t.layout]
        faithful_names = {a for p in t.faithful for a in p.args}
        removed = tuple(x for x in t.biased_targets if x not in faithful_names)
        out.append(
            _task(
                "libero_cf_spatial_focused", t.index, lay, t.name, t.faithful, (), removed=removed
            )
        )
    return tuple(out)


def _cf_object(layouts) -> tuple[TaskSpec, ...]:
    cats = load_categories()
    tasks = []
    for index, (tid, subject) in enumerate(CF_OBJECT_DESIGN):
        lay = layouts[f"libero_object/{tid}"]
        word = cats[lay.category_of(subject)].words[0]
        instruction = f"pick up the {word} and place it in the basket"
        tasks.append(
            _task(
                "libero_cf_object",
                index,
                lay,
                _cf_name(index, instruction),
                (Predicate("in", (subject, _BASKET)),),
                _preds(lay.goal),
            )
        )
    return tuple(tasks)


def _cf_long(layouts) -> tuple[TaskSpec, ...]:
    return tuple(
        _task(
            "libero_cf_long",
            index,
            layouts[f"libero_10/{tid}"],
            _cf_name(index, instruction),
            _preds(atoms),
            _preds(layouts[f"libero_10/{tid}"].goal),
        )
        for index, (tid, instruction, atoms) in enumerate(CF_LONG_DESIGN)
    )


def _cf_ood(layouts) -> tuple[TaskSpec, ...]:
    cats = load_categories()
    tasks = []
    for index, (lid, cat, placement, template, op, receptacle) in enumerate(CF_OOD_DESIGN):
        lay = layouts[lid]
        inst = f"{cat}_1"
        instruction = template.format(x=cats[cat].words[0])
        tasks.append(
            _task(
                "libero_cf_ood",
                index,
                lay,
                _cf_name(index, instruction),
                (Predicate(op, (inst, receptacle)),),
                _preds(lay.goal),
                added=((inst, cat, placement),),
            )
        )
    return tuple(tasks)


def build_suites(layouts: Mapping[str, Layout]) -> dict[str, tuple[TaskSpec, ...]]:
    """Builds every suite from the layout data (pure: same layouts, same registry).

    Args:
        layouts: ``layouts.load_layouts()``.

    Returns:
        Canonical suite name -> tasks in index order.

    Raises:
        ValueError: if a design names an object or region missing from its layout.
    """
    spatial = _cf_spatial(layouts)
    suites = {
        "libero_cf_spatial": spatial,
        "libero_cf_spatial_focused": _cf_focused(spatial, layouts),
        "libero_cf_object": _cf_object(layouts),
        "libero_cf_long": _cf_long(layouts),
        "libero_cf_ood": _cf_ood(layouts),
    }
    for suite in IN_DOMAIN_SUITES:
        suites[suite] = _in_domain(suite, layouts)
    return suites


SUITES: Mapping[str, tuple[TaskSpec, ...]] = MappingProxyType(build_suites(load_layouts()))


# --------------------------------------------------------------------------------------------
# queries


def _suggest(name: str, options) -> str:
    close = difflib.get_close_matches(str(name), list(options), n=3, cutoff=0.4)
    return f"; did you mean {', '.join(map(repr, close))}?" if close else ""


def list_suites() -> tuple[str, ...]:
    """Canonical suite names: the CF suites, then the in-domain LIBERO suites."""
    return tuple(SUITES)


def resolve_suite(name: str) -> str:
    """Canonical name of suite ``name`` (accepts the ``cf_*`` aliases).

    Raises:
        UnknownSuiteError: with the closest names.
    """
    if name in SUITES:
        return name
    if name in ALIASES:
        return ALIASES[name]
    raise UnknownSuiteError(f"unknown suite {name!r}{_suggest(name, list(SUITES) + list(ALIASES))}")


def get_suite(name: str) -> tuple[TaskSpec, ...]:
    """The tasks of suite ``name`` (canonical or alias), in index order."""
    return SUITES[resolve_suite(name)]


def get_task(suite: str, name_or_index: str | int) -> TaskSpec:
    """One task by index or by name.

    Args:
        suite: suite name or alias.
        name_or_index: the index, the task ``name``, or (when unique) its instruction.

    Raises:
        UnknownSuiteError, UnknownTaskError: with the closest names.
    """
    suite = resolve_suite(suite)
    tasks = SUITES[suite]
    if isinstance(name_or_index, int) and not isinstance(name_or_index, bool):
        if 0 <= name_or_index < len(tasks):
            return tasks[name_or_index]
        raise UnknownTaskError(
            f"{suite} has tasks 0..{len(tasks) - 1}; index {name_or_index} is out of range"
        )
    for t in tasks:
        if t.name == name_or_index:
            return t
    by_instruction = [t for t in tasks if t.instruction == name_or_index]
    if len(by_instruction) == 1:
        return by_instruction[0]
    if by_instruction:
        raise UnknownTaskError(
            f"{suite}: instruction {name_or_index!r} is shared by tasks "
            f"{[t.index for t in by_instruction]}; pass the name or the index"
        )
    raise UnknownTaskError(
        f"{suite} has no task {name_or_index!r}{_suggest(name_or_index, [t.name for t in tasks])}"
    )


def in_domain_tasks(layout_id: str) -> tuple[TaskSpec, ...]:
    """The in-domain (L_in) tasks built on layout ``layout_id`` (the LIBERO task itself).

    Raises:
        UnknownLayoutError: with the closest ids.
    """
    get_layout(layout_id)  # raises with suggestions
    return tuple(t for s in IN_DOMAIN_SUITES for t in SUITES[s] if t.layout == layout_id)


# --------------------------------------------------------------------------------------------
# documentation

_PROVENANCE = """\
# LIBERO-CF tasks

Generated by `mjx_cf.scenes.registry.render_tasks_markdown()` (`python tools/make_layout_data.py`
rewrites this file; `tests/test_registry.py` fails if it drifts). Predicates are BDDL atoms on
the names of the layout (`mjx_cf/scenes/data/layouts.json`, parsed from LIBERO's BDDL files).
A task's instruction is its file-name-style `name` with the `NN-` prefix stripped and
underscores turned into spaces, so the two cannot disagree.

## Known upstream vs designed here

Known from the paper and public evaluation harnesses (`libero-cf-facts.md`):
suite names, task counts and horizons; CF-Spatial task 0 ("pick up the cookie box and place
it on the plate", faithful `(on cookies_1 plate_1)`); the biased condition of every CF-Spatial
task (`(on akita_black_bowl_1 plate_1)`); the faithful subject of each CF-Spatial index
(cookies_1: 0, 2, 3, 7, 8; ramekin: 1, 4, 5, 10, 14; akita_black_bowl_2: 6, 9, 11, 12, 13,
named by a spatial phrase); CF-Focused = CF-Spatial with the training-task objects removed;
the instruction comes from the file name. The in-domain suites are LIBERO's own tasks.

Designed here (the upstream lists were not public):
* CF-Spatial: which LIBERO-Spatial layout each task uses, chosen so the subject is free
  (nothing stacked on it, not in a drawer; libero_spatial/3 and /5 are avoided for the
  box/ramekin); the second bowl is named with LIBERO-Spatial's own phrase for its `:init`
  placement, which differs from the first bowl's in that layout.
* CF-Focused: `removed_objects` = biased subjects not used by the faithful goal
  (akita_black_bowl_1); its biased goal is empty (its subject is gone).
* CF-Object: a matching of LIBERO-Object layouts to groceries present in them but not their
  target, every grocery used once.
* CF-Long: two-step goals recombining sub-goals LIBERO-90 poses in the same scenes, each with a
  new target.
* CF-OOD: one object from the OOD pool (registered in LIBERO, used by no standard task; sizes
  estimated, see `categories.json`) per task, placed on a free region or replacing a background
  object, to be put on/in the layout's receptacle.
"""


def _cell(preds: tuple[Predicate, ...]) -> str:
    return "<br>".join(f"`{p}`" for p in preds) if preds else "—"


def render_tasks_markdown() -> str:
    """The full task list of every suite as Markdown (the contents of ``docs/TASKS.md``)."""
    lines = [_PROVENANCE]
    alias = {v: k for k, v in ALIASES.items()}
    for suite, tasks in SUITES.items():
        title = f"`{suite}`" + (f" (alias `{alias[suite]}`)" if suite in alias else " (in-domain)")
        lines += [
            f"## {title}: {len(tasks)} tasks, max {MAX_STEPS[suite]} steps",
            "",
            "| # | instruction | faithful | biased | layout | scene changes |",
            "|---|---|---|---|---|---|",
        ]
        for t in tasks:
            changes = [f"removed `{x}`" for x in t.removed_objects] + [
                f"added `{n}` ({c}) at `{p}`" for n, c, p in t.added_objects
            ]
            lines.append(
                f"| {t.index} | {t.instruction} | {_cell(t.faithful)} | {_cell(t.biased)} "
                f"| `{t.layout}` | {'<br>'.join(changes) or '—'} |"
            )
        lines.append("")
    return "\n".join(lines)
