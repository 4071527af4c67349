"""LIBERO layouts and object categories, read from the package's compact JSON data.

``data/layouts.json`` holds the 40 standard LIBERO layouts (libero_spatial, libero_object,
libero_goal, libero_10), derived from LIBERO's BDDL files by ``tools/make_layout_data.py``;
``data/categories.json`` holds one collision-proxy / appearance record per object category.
Neither needs the ``libero`` package at runtime.

A layout id is ``"<suite>/<task_id>"``, e.g. ``"libero_spatial/3"``.
"""

from __future__ import annotations

import difflib
import functools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from mjx_cf.scenes.bddl import Instance, Region

__all__ = [
    "DATA_DIR",
    "FIXTURE_TEMPLATES",
    "OBJECT_TEMPLATES",
    "Category",
    "Layout",
    "LayoutDataError",
    "UnknownCategoryError",
    "UnknownLayoutError",
    "get_category",
    "get_layout",
    "load_categories",
    "load_layouts",
    "ood_pool",
    "parse_categories",
    "parse_layouts",
]

DATA_DIR = Path(__file__).parent / "data"
LAYOUT_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
OBJECT_TEMPLATES = ("solid", "open_container", "flat")
FIXTURE_TEMPLATES = ("cabinet", "stove", "rack", "caddy", "microwave", "table")

Atom = tuple[str, ...]


class LayoutDataError(ValueError):
    """Malformed layout/category data; the message names the file, the entry and the field."""


class UnknownLayoutError(KeyError):
    """An unknown layout id; the message lists the closest ids."""

    def __str__(self) -> str:
        return str(self.args[0])


class UnknownCategoryError(KeyError):
    """An unknown category name; the message lists the closest names."""

    def __str__(self) -> str:
        return str(self.args[0])


def _suggest(name: str, options) -> str:
    close = difflib.get_close_matches(name, list(options), n=3, cutoff=0.5)
    return f"; did you mean {', '.join(map(repr, close))}?" if close else ""


@dataclass(frozen=True)
class Layout:
    """One LIBERO layout: the instances, regions and initial/goal conditions of one BDDL file.

    Attributes:
        id: ``"<suite>/<task_id>"``.
        suite: ``libero_spatial`` | ``libero_object`` | ``libero_goal`` | ``libero_10``.
        task_id: index of the task in LIBERO's suite order.
        name: the BDDL file stem, e.g. ``KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it``.
        language: the instruction LIBERO sends, derived from the file name.
        bddl_language: the BDDL ``:language`` field (lower-cased; may disagree with ``language``).
        fixtures: fixture instances (the workspace ``main_table``/``floor``/... first).
        objects: movable object instances.
        regions: named regions (full names, ``f"{target}_{local}"``).
        init: initial-state atoms, e.g. ``('on', 'akita_black_bowl_1', 'cookies_1')``.
        goal: goal atoms (the LIBERO training task of this layout).
        obj_of_interest: LIBERO's ``:obj_of_interest`` names.
    """

    id: str
    suite: str
    task_id: int
    name: str
    language: str
    bddl_language: str
    fixtures: tuple[Instance, ...]
    objects: tuple[Instance, ...]
    regions: tuple[Region, ...]
    init: tuple[Atom, ...]
    goal: tuple[Atom, ...]
    obj_of_interest: tuple[str, ...]

    @property
    def instances(self) -> tuple[Instance, ...]:
        """Fixtures then objects."""
        return self.fixtures + self.objects

    @property
    def instance_names(self) -> tuple[str, ...]:
        return tuple(i.name for i in self.instances)

    @property
    def region_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.regions)

    def category_of(self, name: str) -> str:
        """The category of instance ``name``."""
        for inst in self.instances:
            if inst.name == name:
                return inst.category
        raise KeyError(f"{self.id}: no instance {name!r}{_suggest(name, self.instance_names)}")

    def region(self, name: str) -> Region:
        """The region called ``name`` (full name)."""
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(f"{self.id}: no region {name!r}{_suggest(name, self.region_names)}")

    def placement_of(self, name: str) -> Atom | None:
        """The ``:init`` ``on``/``in`` atom that places instance ``name``, or ``None``."""
        for atom in self.init:
            if atom[0] in ("on", "in") and atom[1] == name:
                return atom
        return None


@dataclass(frozen=True)
class Category:
    """Collision proxy and appearance of one object/fixture category.

    Attributes:
        name: category name as in BDDL (``akita_black_bowl``).
        kind: ``object`` (movable) or ``fixture``.
        template: proxy geometry: ``solid`` | ``open_container`` | ``flat`` for objects; a fixture
            template (``cabinet``, ``stove``, ``rack``, ``caddy``, ``microwave``, ``table``).
        size: full extents ``(x, y, z)`` in metres, z up.
        mass: kg (objects: at least 0.05, see categories.json ``note``).
        rgb: appearance colour in [0, 1].
        words: what people call it; ``words[0]`` is used in generated instructions.
        size_source: ``measured`` (LIBERO assets), ``libero_problem`` (LIBERO arena constant) or
            ``estimated`` (designed here, no asset measurement available).
        used_in: layout ids of the standard tasks that contain it (empty: OOD pool).
    """

    name: str
    kind: str
    template: str
    size: tuple[float, float, float]
    mass: float
    rgb: tuple[float, float, float]
    words: tuple[str, ...]
    size_source: str
    used_in: tuple[str, ...]

    @property
    def ood(self) -> bool:
        """True for categories used by no standard LIBERO task."""
        return not self.used_in

    @property
    def shape_class(self) -> str:
        """The observation's shape class: ``solid`` | ``open_container`` | ``flat`` | ``fixture``."""
        return self.template if self.template in OBJECT_TEMPLATES else "fixture"


# --------------------------------------------------------------------------------------------
# parsing with field-naming validation


def _need(d, key: str, typ, where: str):
    if not isinstance(d, Mapping):
        raise LayoutDataError(f"{where}: expected an object, got {type(d).__name__}")
    if key not in d:
        raise LayoutDataError(f"{where}: missing field {key!r}")
    val = d[key]
    if not isinstance(val, typ) or (typ is int and isinstance(val, bool)):
        names = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
        raise LayoutDataError(
            f"{where}: field {key!r} must be {names}, got {type(val).__name__} {val!r}"
        )
    return val


def _str_list(val, where: str) -> tuple[str, ...]:
    if not isinstance(val, list) or not all(isinstance(x, str) for x in val):
        raise LayoutDataError(f"{where}: expected a list of strings, got {val!r}")
    return tuple(val)


def _numbers(val, n: int, where: str) -> tuple[float, ...]:
    if (
        not isinstance(val, list)
        or len(val) != n
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in val)
    ):
        raise LayoutDataError(f"{where}: expected {n} numbers, got {val!r}")
    return tuple(float(x) for x in val)


def _instances(val, where: str) -> tuple[Instance, ...]:
    if not isinstance(val, list):
        raise LayoutDataError(f"{where}: expected a list, got {type(val).__name__}")
    return tuple(
        Instance(_need(d, "name", str, f"{where}[{i}]"), _need(d, "category", str, f"{where}[{i}]"))
        for i, d in enumerate(val)
    )


def _regions(val, where: str) -> tuple[Region, ...]:
    if not isinstance(val, list):
        raise LayoutDataError(f"{where}: expected a list, got {type(val).__name__}")
    out = []
    for i, d in enumerate(val):
        w = f"{where}[{i}]"
        ranges = tuple(
            _numbers(r, 4, f"{w}.ranges[{j}]") for j, r in enumerate(_need(d, "ranges", list, w))
        )
        yaw = d.get("yaw_rotation")
        out.append(
            Region(
                name=_need(d, "name", str, w),
                target=_need(d, "target", str, w),
                ranges=ranges,  # type: ignore[arg-type]
                yaw_rotation=None if yaw is None else _numbers(yaw, 2, f"{w}.yaw_rotation"),  # type: ignore[arg-type]
            )
        )
    return tuple(out)


def _atoms(val, where: str) -> tuple[Atom, ...]:
    if not isinstance(val, list):
        raise LayoutDataError(f"{where}: expected a list of atoms, got {type(val).__name__}")
    out = []
    for i, atom in enumerate(val):
        a = _str_list(atom, f"{where}[{i}]")
        if len(a) < 2:
            raise LayoutDataError(f"{where}[{i}]: atom {atom!r} needs an operator and an argument")
        out.append(a)
    return tuple(out)


def _layout(key: str, d, source: str) -> Layout:
    where = f"{source}: layout {key!r}"
    lay = Layout(
        id=key,
        suite=_need(d, "suite", str, where),
        task_id=_need(d, "task_id", int, where),
        name=_need(d, "name", str, where),
        language=_need(d, "language", str, where),
        bddl_language=_need(d, "bddl_language", str, where),
        fixtures=_instances(_need(d, "fixtures", list, where), f"{where}.fixtures"),
        objects=_instances(_need(d, "objects", list, where), f"{where}.objects"),
        regions=_regions(_need(d, "regions", list, where), f"{where}.regions"),
        init=_atoms(_need(d, "init", list, where), f"{where}.init"),
        goal=_atoms(_need(d, "goal", list, where), f"{where}.goal"),
        obj_of_interest=_str_list(
            _need(d, "obj_of_interest", list, where), f"{where}.obj_of_interest"
        ),
    )
    if key != f"{lay.suite}/{lay.task_id}":
        raise LayoutDataError(
            f"{where}: key must be '<suite>/<task_id>' = {lay.suite}/{lay.task_id}"
        )
    known = set(lay.instance_names) | set(lay.region_names)
    for field, atoms in (("init", lay.init), ("goal", lay.goal)):
        for atom in atoms:
            for arg in atom[1:]:
                if arg not in known:
                    raise LayoutDataError(
                        f"{where}.{field}: {atom!r} names unknown object/region {arg!r}"
                    )
    return lay


def parse_layouts(data, source: str = "<data>") -> dict[str, Layout]:
    """Validates and converts the contents of a ``layouts.json`` file.

    Args:
        data: the decoded JSON, ``{"layouts": {"<suite>/<task_id>": {...}, ...}, ...}``.
        source: name used in error messages.

    Returns:
        Layouts by id, in file order.

    Raises:
        LayoutDataError: naming the layout and the field that is missing or malformed.
    """
    layouts = _need(data, "layouts", dict, source)
    return {key: _layout(key, d, source) for key, d in layouts.items()}


def parse_categories(data, source: str = "<data>") -> dict[str, Category]:
    """Validates and converts the contents of a ``categories.json`` file (see :class:`Category`).

    Raises:
        LayoutDataError: naming the category and the field that is missing or malformed.
    """
    cats = _need(data, "categories", dict, source)
    out = {}
    for name, d in cats.items():
        w = f"{source}: category {name!r}"
        kind = _need(d, "kind", str, w)
        template = _need(d, "template", str, w)
        allowed = OBJECT_TEMPLATES if kind == "object" else FIXTURE_TEMPLATES
        if kind not in ("object", "fixture"):
            raise LayoutDataError(f"{w}: field 'kind' must be 'object' or 'fixture', got {kind!r}")
        if template not in allowed:
            raise LayoutDataError(
                f"{w}: field 'template' must be one of {allowed} for a {kind}, got {template!r}"
            )
        size = _numbers(_need(d, "size", list, w), 3, f"{w}.size")
        rgb = _numbers(_need(d, "rgb", list, w), 3, f"{w}.rgb")
        mass = float(_need(d, "mass", (int, float), w))
        if min(size) < 0 or mass <= 0:
            raise LayoutDataError(f"{w}: fields 'size' must be >= 0 and 'mass' > 0")
        if not all(0.0 <= c <= 1.0 for c in rgb):
            raise LayoutDataError(f"{w}: field 'rgb' must lie in [0, 1], got {rgb}")
        words = _str_list(_need(d, "words", list, w), f"{w}.words")
        if not words:
            raise LayoutDataError(f"{w}: field 'words' must not be empty")
        out[name] = Category(
            name=name,
            kind=kind,
            template=template,
            size=size,  # type: ignore[arg-type]
            mass=mass,
            rgb=rgb,  # type: ignore[arg-type]
            words=words,
            size_source=_need(d, "size_source", str, w),
            used_in=_str_list(_need(d, "used_in", list, w), f"{w}.used_in"),
        )
    return out


# --------------------------------------------------------------------------------------------
# cached loaders


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LayoutDataError(
            f"{path} is missing; regenerate it with `python tools/make_layout_data.py`"
        ) from None
    except json.JSONDecodeError as e:
        raise LayoutDataError(f"{path}: invalid JSON ({e})") from None


@functools.cache
def load_layouts() -> Mapping[str, Layout]:
    """All 40 standard LIBERO layouts by id (read once, read-only mapping)."""
    path = DATA_DIR / "layouts.json"
    return MappingProxyType(parse_layouts(_read_json(path), str(path)))


@functools.cache
def load_categories() -> Mapping[str, Category]:
    """All categories with a collision proxy, by name (read once, read-only mapping)."""
    path = DATA_DIR / "categories.json"
    return MappingProxyType(parse_categories(_read_json(path), str(path)))


@functools.cache
def ood_pool() -> tuple[str, ...]:
    """Categories registered in LIBERO but used by none of the 40 standard tasks.

    Only some of them have a proxy in :func:`load_categories` (those CF-OOD uses).
    """
    path = DATA_DIR / "categories.json"
    return _str_list(_need(_read_json(path), "ood_pool", list, str(path)), f"{path}.ood_pool")


def get_layout(layout_id: str) -> Layout:
    """The layout ``"<suite>/<task_id>"``.

    Raises:
        UnknownLayoutError: with the closest ids.
    """
    layouts = load_layouts()
    try:
        return layouts[layout_id]
    except KeyError:
        raise UnknownLayoutError(
            f"unknown layout {layout_id!r}{_suggest(layout_id, layouts)} "
            f"(ids are '<suite>/<task_id>' with suite in {LAYOUT_SUITES})"
        ) from None


def get_category(name: str) -> Category:
    """The category ``name``.

    Raises:
        UnknownCategoryError: with the closest names.
    """
    cats = load_categories()
    try:
        return cats[name]
    except KeyError:
        raise UnknownCategoryError(f"unknown category {name!r}{_suggest(name, cats)}") from None
