"""A small reader for LIBERO's BDDL problem files.

LIBERO describes every task as a BDDL (PDDL-style) s-expression file: fixtures, objects,
named placement regions, an ``:init`` state and a ``:goal``. This module parses those files
into a frozen :class:`BDDLProblem` without importing LIBERO, ``bddl`` or robosuite. It is
used offline by ``tools/make_layout_data.py``; at runtime the compact
``mjx_cf/scenes/data/layouts.json`` is read instead, so the ``libero`` package is never needed.

Conventions follow LIBERO's own parser (``libero/libero/envs/bddl_utils.py``):

* the whole text is lower-cased and ``;`` comments are dropped (as ``bddl.parsing.scan_tokens``);
* a region ``(name (:target T) ...)`` is registered under the full name ``T_name``;
* when ``:yaw_rotation`` lists several pairs, the last one wins;
* ``:goal`` is an ``(And ...)`` of atoms; it is flattened to a tuple of atoms.
"""

from __future__ import annotations

import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "BDDLError",
    "BDDLProblem",
    "Instance",
    "Region",
    "find_bddl_dir",
    "instruction_from_filename",
    "parse_bddl",
    "parse_sexpr",
    "read_bddl",
]

Atom = tuple[str, ...]


class BDDLError(ValueError):
    """Malformed BDDL text. The message names the source file and the offending field/token."""


@dataclass(frozen=True)
class Instance:
    """One fixture or object instance, e.g. ``Instance('plate_1', 'plate')``."""

    name: str
    category: str


@dataclass(frozen=True)
class Region:
    """A named region.

    Attributes:
        name: full name as referenced by predicates, ``f"{target}_{local_name}"``.
        target: the fixture/object the region belongs to (``main_table``, ``basket_1``).
        ranges: placement rectangles ``(xmin, ymin, xmax, ymax)`` in metres, in the target's
            frame; empty for regions that are defined by the target itself (drawers, cook region).
        yaw_rotation: ``(yaw_min, yaw_max)`` in radians, or ``None`` when not given.
    """

    name: str
    target: str
    ranges: tuple[tuple[float, float, float, float], ...] = ()
    yaw_rotation: tuple[float, float] | None = None


@dataclass(frozen=True)
class BDDLProblem:
    """A parsed BDDL problem file (all names lower-case).

    Attributes:
        problem_name: the ``(problem NAME)`` token, e.g. ``libero_tabletop_manipulation``.
        language: the ``:language`` words joined by single spaces.
        fixtures: fixtures in file order.
        objects: objects in file order.
        regions: regions in file order.
        init: ``:init`` atoms, e.g. ``('on', 'plate_1', 'main_table_plate_region')``.
        goal: ``:goal`` atoms with the top-level ``and`` flattened.
        obj_of_interest: names listed under ``:obj_of_interest`` (instances or regions).
        source: where the text came from (a path or ``<string>``), for error messages.
    """

    problem_name: str
    language: str
    fixtures: tuple[Instance, ...]
    objects: tuple[Instance, ...]
    regions: tuple[Region, ...]
    init: tuple[Atom, ...]
    goal: tuple[Atom, ...]
    obj_of_interest: tuple[str, ...]
    source: str = "<string>"

    def region(self, name: str) -> Region:
        """Returns the region called ``name`` (full name)."""
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(f"{self.source}: no region {name!r}")


# --------------------------------------------------------------------------------------------
# s-expressions

_TOKEN_RE = re.compile(r"[()]|[^\s()]+")


def parse_sexpr(text: str, source: str = "<string>") -> list:
    """Parses one s-expression into nested Python lists of lower-case string tokens.

    Args:
        text: the file contents. ``;`` starts a comment up to the end of the line.
        source: name used in error messages.

    Returns:
        The single top-level list.

    Raises:
        BDDLError: unbalanced parentheses, an empty text, or trailing tokens.
    """
    text = re.sub(r";.*", "", text).lower()
    stack: list[list] = []
    top: list | None = None
    for match in _TOKEN_RE.finditer(text):
        tok = match.group(0)
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if not stack:
                raise BDDLError(
                    f"{source}: unbalanced ')' at character {match.start()}; remove it or add "
                    "the missing '('"
                )
            done = stack.pop()
            if stack:
                stack[-1].append(done)
            elif top is None:
                top = done
            else:
                raise BDDLError(f"{source}: more than one top-level expression")
        else:
            if not stack:
                raise BDDLError(
                    f"{source}: token {tok!r} outside any parentheses at character {match.start()}"
                )
            stack[-1].append(tok)
    if stack:
        raise BDDLError(f"{source}: {len(stack)} unclosed '(' at end of text; add the missing ')'")
    if top is None:
        raise BDDLError(f"{source}: no s-expression found (empty file?)")
    return top


# --------------------------------------------------------------------------------------------
# sections

_KNOWN_SECTIONS = (
    ":domain",
    ":requirements",
    ":language",
    ":regions",
    ":fixtures",
    ":objects",
    ":obj_of_interest",
    ":init",
    ":goal",
    ":scene_properties",
)


def _err(source: str, field: str, msg: str) -> BDDLError:
    return BDDLError(f"{source}: field {field}: {msg}")


def _parse_typed_list(group: list, field: str, source: str) -> tuple[Instance, ...]:
    """``a b - cat c - cat2`` -> instances (the PDDL typed-list form)."""
    out: list[Instance] = []
    pending: list[str] = []
    items = group[1:]
    i = 0
    while i < len(items):
        tok = items[i]
        if isinstance(tok, list):
            raise _err(source, field, f"unexpected nested list {tok!r}; expected 'name - category'")
        if tok == "-":
            if i + 1 >= len(items) or isinstance(items[i + 1], list):
                raise _err(source, field, "'-' is not followed by a category name")
            if not pending:
                raise _err(source, field, f"category {items[i + 1]!r} has no instance names")
            out.extend(Instance(name, items[i + 1]) for name in pending)
            pending = []
            i += 2
        else:
            pending.append(tok)
            i += 1
    if pending:
        raise _err(source, field, f"instances {pending!r} have no '- category'")
    return tuple(out)


def _float(tok, field: str, source: str) -> float:
    if isinstance(tok, list):
        raise _err(source, field, f"expected a number, got the list {tok!r}")
    try:
        return float(tok)
    except ValueError:
        raise _err(source, field, f"{tok!r} is not a number") from None


def _parse_region(region: list, source: str) -> Region:
    if not region or isinstance(region[0], list):
        raise _err(source, ":regions", f"region {region!r} does not start with a name")
    local = region[0]
    field = f":regions/{local}"
    target = None
    ranges: list[tuple[float, float, float, float]] = []
    yaw = None
    for attr in region[1:]:
        if not isinstance(attr, list) or not attr:
            raise _err(source, field, f"unexpected token {attr!r}; expected '(:attribute ...)'")
        key = attr[0]
        if key == ":target":
            if len(attr) != 2 or isinstance(attr[1], list):
                raise _err(source, f"{field}/:target", f"expected one name, got {attr[1:]!r}")
            target = attr[1]
        elif key == ":ranges":
            if len(attr) != 2 or not isinstance(attr[1], list):
                raise _err(source, f"{field}/:ranges", "expected '(:ranges ((x0 y0 x1 y1) ...))'")
            for rect in attr[1]:
                if not isinstance(rect, list) or len(rect) != 4:
                    raise _err(source, f"{field}/:ranges", f"range {rect!r} must have 4 numbers")
                xmin, ymin, xmax, ymax = (_float(x, f"{field}/:ranges", source) for x in rect)
                if xmin > xmax or ymin > ymax:
                    raise _err(source, f"{field}/:ranges", f"range {rect!r} has min > max")
                ranges.append((xmin, ymin, xmax, ymax))
        elif key == ":yaw_rotation":
            if len(attr) != 2 or not isinstance(attr[1], list) or not attr[1]:
                raise _err(source, f"{field}/:yaw_rotation", "expected '(:yaw_rotation ((a b)))'")
            for pair in attr[1]:
                if not isinstance(pair, list) or len(pair) != 2:
                    raise _err(source, f"{field}/:yaw_rotation", f"{pair!r} must have 2 numbers")
                yaw = tuple(_float(x, f"{field}/:yaw_rotation", source) for x in pair)
        elif key == ":rgba":
            pass  # display-only colour of the region marker
        else:
            raise _err(source, field, f"unknown region attribute {key!r}")
    if target is None:
        raise _err(source, field, "missing (:target NAME)")
    return Region(f"{target}_{local}", target, tuple(ranges), yaw)


def _parse_atom(expr, field: str, source: str) -> Atom:
    if not isinstance(expr, list) or not expr:
        raise _err(source, field, f"expected a predicate '(op arg ...)', got {expr!r}")
    if any(isinstance(x, list) for x in expr):
        raise _err(source, field, f"nested expression in predicate {expr!r}")
    return tuple(expr)


def _parse_goal(group: list, source: str) -> tuple[Atom, ...]:
    if len(group) != 2:
        raise _err(source, ":goal", f"expected exactly one expression, got {len(group) - 1}")
    expr = group[1]
    if isinstance(expr, list) and expr and expr[0] == "and":
        return tuple(_parse_atom(e, ":goal", source) for e in expr[1:])
    return (_parse_atom(expr, ":goal", source),)


def parse_bddl(text: str, source: str = "<string>") -> BDDLProblem:
    """Parses the text of a LIBERO BDDL problem file.

    Args:
        text: the file contents.
        source: name used in error messages (the path when reading a file).

    Returns:
        The parsed problem; all names lower-case.

    Raises:
        BDDLError: naming ``source`` and the offending field or token.
    """
    tree = parse_sexpr(text, source)
    if not tree or tree[0] != "define":
        raise BDDLError(f"{source}: expected '(define (problem NAME) ...)', got {tree[:1]!r}")
    problem_name = None
    language = None
    fixtures: tuple[Instance, ...] = ()
    objects: tuple[Instance, ...] = ()
    regions: list[Region] = []
    init: tuple[Atom, ...] = ()
    goal: tuple[Atom, ...] | None = None
    interest: tuple[str, ...] = ()
    for group in tree[1:]:
        if not isinstance(group, list) or not group or isinstance(group[0], list):
            raise BDDLError(f"{source}: unexpected top-level token {group!r}")
        key = group[0]
        if key == "problem":
            if len(group) != 2 or isinstance(group[1], list):
                raise _err(source, "problem", f"expected '(problem NAME)', got {group!r}")
            problem_name = group[1]
        elif key == ":language":
            if any(isinstance(x, list) for x in group[1:]):
                raise _err(source, ":language", "parentheses are not allowed in the instruction")
            language = " ".join(group[1:])
        elif key == ":regions":
            regions.extend(_parse_region(r, source) for r in group[1:])
        elif key == ":fixtures":
            fixtures = _parse_typed_list(group, ":fixtures", source)
        elif key == ":objects":
            objects = _parse_typed_list(group, ":objects", source)
        elif key == ":obj_of_interest":
            if any(isinstance(x, list) for x in group[1:]):
                raise _err(source, ":obj_of_interest", "expected plain names")
            interest = tuple(group[1:])
        elif key == ":init":
            init = tuple(_parse_atom(e, ":init", source) for e in group[1:])
        elif key == ":goal":
            goal = _parse_goal(group, source)
        elif key in _KNOWN_SECTIONS:
            pass
        else:
            import difflib

            close = difflib.get_close_matches(key, ("problem",) + _KNOWN_SECTIONS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise BDDLError(f"{source}: unknown section {key!r}{hint}")
    if problem_name is None:
        raise _err(source, "problem", "missing '(problem NAME)'")
    if language is None:
        raise _err(source, ":language", "missing section")
    if goal is None:
        raise _err(source, ":goal", "missing section")
    names = [i.name for i in fixtures + objects]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise _err(source, ":objects", f"instance names declared twice: {dup}")
    region_names = [r.name for r in regions]
    dup = sorted({n for n in region_names if region_names.count(n) > 1})
    if dup:
        raise _err(source, ":regions", f"regions declared twice: {dup}")
    known = set(names) | set(region_names)
    for field, atoms in ((":init", init), (":goal", goal)):
        for atom in atoms:
            for arg in atom[1:]:
                if arg not in known:
                    raise _err(source, field, f"{atom!r} names unknown object/region {arg!r}")
    for name in interest:
        if name not in known:
            raise _err(source, ":obj_of_interest", f"unknown instance or region {name!r}")
    return BDDLProblem(
        problem_name=problem_name,
        language=language,
        fixtures=fixtures,
        objects=objects,
        regions=tuple(regions),
        init=init,
        goal=goal,
        obj_of_interest=interest,
        source=source,
    )


def read_bddl(path: str | Path) -> BDDLProblem:
    """Reads and parses one ``.bddl`` file (see :func:`parse_bddl`)."""
    path = Path(path)
    return parse_bddl(path.read_text(), source=str(path))


# --------------------------------------------------------------------------------------------
# helpers


def instruction_from_filename(stem: str) -> str:
    """The instruction LIBERO (and LIBERO-CF) sends to the policy, derived from a file name.

    Strips a ``.bddl`` suffix, a leading ``NN-`` task-number prefix (LIBERO-CF) and a leading
    upper-case scene prefix such as ``KITCHEN_SCENE3_`` (LIBERO-10/90), then turns underscores
    into spaces. Example: ``"03-pick_up_the_cookie_box"`` -> ``"pick up the cookie box"``.
    """
    stem = stem.removesuffix(".bddl")
    stem = re.sub(r"^\d+-", "", stem)
    stem = re.sub(r"^[A-Z_]*SCENE\d+_", "", stem)
    return " ".join(stem.split("_"))


def find_bddl_dir() -> Path:
    """Locates ``libero/libero/bddl_files`` of an installed ``libero`` package without importing it.

    (Importing ``libero.libero`` writes a config file under ``~/.libero``; this avoids that.)

    Raises:
        FileNotFoundError: when the package is not installed; install it with
            ``pip install --no-deps libero``.
    """
    spec = importlib.util.find_spec("libero")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "the 'libero' package is not installed; run `pip install --no-deps libero` "
            "(only needed to regenerate mjx_cf/scenes/data/layouts.json)"
        )
    for root in spec.submodule_search_locations:
        cand = Path(root) / "libero" / "bddl_files"
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"no libero/bddl_files under {list(spec.submodule_search_locations)}")
