"""BDDL reader: inline well-formed/malformed problems (always run) and LIBERO's real files."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from mjx_cf.scenes.bddl import (
    BDDLError,
    Instance,
    find_bddl_dir,
    instruction_from_filename,
    parse_bddl,
    parse_sexpr,
    read_bddl,
)

ROOT = Path(__file__).resolve().parents[1]
FACTS = Path("/work/shared/reference/libero_layouts.json")
SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")

GOOD = """
; a comment (dropped)
(define (problem LIBERO_Tabletop_Manipulation)
  (:domain robosuite)
  (:language Pick the Bowl and place it on the plate)
  (:regions
    (plate_region (:target main_table) (:ranges ((0.05 0.19 0.07 0.21))))
    (cabinet_region (:target main_table)
       (:ranges ((0.02 -0.28 0.04 -0.26) (0.1 0.1 0.2 0.2)))
       (:yaw_rotation ((0.0 0.0) (2.66 2.72))))
    (top_region (:target wooden_cabinet_1))
  )
  (:fixtures main_table - table wooden_cabinet_1 - wooden_cabinet)
  (:objects bowl_1 bowl_2 - akita_black_bowl plate_1 - plate)
  (:obj_of_interest bowl_1 plate_1)
  (:init (On bowl_1 main_table_plate_region) (On bowl_2 bowl_1) (Open wooden_cabinet_1_top_region))
  (:goal (And (On bowl_1 plate_1) (Close wooden_cabinet_1_top_region)))
)
"""


def test_parse_good_inline():
    p = parse_bddl(GOOD)
    assert p.problem_name == "libero_tabletop_manipulation"
    assert p.language == "pick the bowl and place it on the plate"
    assert p.fixtures == (
        Instance("main_table", "table"),
        Instance("wooden_cabinet_1", "wooden_cabinet"),
    )
    assert [(o.name, o.category) for o in p.objects] == [
        ("bowl_1", "akita_black_bowl"),
        ("bowl_2", "akita_black_bowl"),
        ("plate_1", "plate"),
    ]
    assert [r.name for r in p.regions] == [
        "main_table_plate_region",
        "main_table_cabinet_region",
        "wooden_cabinet_1_top_region",
    ]
    cab = p.region("main_table_cabinet_region")
    assert cab.target == "main_table"
    assert cab.ranges == ((0.02, -0.28, 0.04, -0.26), (0.1, 0.1, 0.2, 0.2))
    assert cab.yaw_rotation == (2.66, 2.72)  # last pair wins, as in LIBERO
    assert p.region("main_table_plate_region").yaw_rotation is None
    assert p.region("wooden_cabinet_1_top_region").ranges == ()
    assert p.init == (
        ("on", "bowl_1", "main_table_plate_region"),
        ("on", "bowl_2", "bowl_1"),
        ("open", "wooden_cabinet_1_top_region"),
    )
    assert p.goal == (("on", "bowl_1", "plate_1"), ("close", "wooden_cabinet_1_top_region"))
    assert p.obj_of_interest == ("bowl_1", "plate_1")


def test_goal_without_and_is_one_atom():
    text = GOOD.replace(
        "(:goal (And (On bowl_1 plate_1) (Close wooden_cabinet_1_top_region)))",
        "(:goal (On bowl_1 plate_1))",
    )
    assert parse_bddl(text).goal == (("on", "bowl_1", "plate_1"),)


def test_sexpr_nesting():
    assert parse_sexpr("(a (b c) (d (e)))") == ["a", ["b", "c"], ["d", ["e"]]]


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ("(:goal (And", "(:goal ((And", "unclosed"),
        ("(:init (On", "(:init On (On", "field :init"),
        ("(0.05 0.19 0.07 0.21)", "(0.05 0.19 0.07)", "plate_region/:ranges"),
        ("(0.05 0.19 0.07 0.21)", "(0.05 abc 0.07 0.21)", "'abc' is not a number"),
        ("(0.05 0.19 0.07 0.21)", "(0.07 0.19 0.05 0.21)", "min > max"),
        ("plate_1 - plate)", "plate_1 -)", "not followed by a category"),
        ("plate_1 - plate)", "plate_1)", "have no '- category'"),
        ("(:obj_of_interest", "(:obj_of_intrest", "did you mean ':obj_of_interest'"),
        ("(On bowl_1 plate_1)", "(On bowl_1 plate_9)", "unknown object/region 'plate_9'"),
        ("(On bowl_1 plate_1)", "(On bowl_1 (plate_1))", "nested expression"),
        ("(:target main_table) (:ranges ((0.05", "(:ranges ((0.05", "missing (:target NAME)"),
        ("(:language Pick the Bowl and place it on the plate)", "", "field :language"),
        ("(:goal (And (On bowl_1 plate_1) (Close wooden_cabinet_1_top_region)))", "", ":goal"),
        ("bowl_1 bowl_2 - akita_black_bowl", "bowl_1 bowl_1 - akita_black_bowl", "declared twice"),
        ("(:yaw_rotation ((0.0 0.0) (2.66 2.72)))", "(:yaw_rotation ((0.0)))", "2 numbers"),
        (
            "(:target wooden_cabinet_1))",
            "(:target wooden_cabinet_1) (:size 3))",
            "unknown region attribute",
        ),
    ],
)
def test_malformed_inline_names_file_and_field(old, new, needle):
    assert old in GOOD
    with pytest.raises(BDDLError) as e:
        parse_bddl(GOOD.replace(old, new, 1), source="bad.bddl")
    msg = str(e.value)
    assert msg.startswith("bad.bddl:"), msg
    assert needle in msg, msg


@pytest.mark.parametrize(
    "text, needle",
    [
        ("", "no s-expression"),
        ("(define (problem x)))", "unbalanced ')'"),
        ("define (problem x)", "outside any parentheses"),
        ("(define (problem x)) (define)", "more than one top-level"),
        ("(problem x)", "expected '(define"),
    ],
)
def test_malformed_structure(text, needle):
    with pytest.raises(BDDLError, match="^t.bddl:") as e:
        parse_bddl(text, source="t.bddl")
    assert needle in str(e.value)


@pytest.mark.parametrize(
    "stem, expected",
    [
        ("pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
         "pick up the black bowl on the stove and place it on the plate"),
        ("KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it",
         "turn on the stove and put the moka pot on it"),
        ("KITCHEN_SCENE10_close_the_top_drawer_of_the_cabinet", "close the top drawer of the cabinet"),
        ("LIVING_ROOM_SCENE2_put_both_moka_pots.bddl", "put both moka pots"),
        ("03-pick_up_the_cookie_box_and_place_it_on_the_plate",
         "pick up the cookie box and place it on the plate"),
    ],
)  # fmt: skip
def test_instruction_from_filename(stem, expected):
    assert instruction_from_filename(stem) == expected


# ---------------------------------------------------------------------------------------------
# real LIBERO files (the PyPI `libero` package ships them; install with --no-deps)


@pytest.fixture(scope="module")
def bddl_dir():
    pytest.importorskip("libero", reason="LIBERO BDDL files need `pip install --no-deps libero`")
    return find_bddl_dir()


@pytest.fixture(scope="module")
def facts():
    if not FACTS.exists():
        pytest.skip(f"reference facts {FACTS} not available")
    return json.loads(FACTS.read_text())


def _tool():
    spec = importlib.util.spec_from_file_location(
        "make_layout_data", ROOT / "tools/make_layout_data.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_shipped_bddl_file_parses(bddl_dir):
    paths = sorted(bddl_dir.glob("*/*.bddl"))
    assert len(paths) >= 130  # 10 + 10 + 10 + 10 + 90
    for path in paths:
        prob = read_bddl(path)
        assert prob.goal and prob.objects, path


def test_real_files_match_reference_facts(bddl_dir, facts):
    assert len(facts) == 40
    for e in facts:
        p = read_bddl(bddl_dir / e["bddl_file"])
        where = e["bddl_file"]
        assert p.problem_name == e["problem_class"], where
        assert p.language == e["bddl_language"], where
        assert [(i.name, i.category) for i in p.fixtures] == [
            (f["name"], f["category"]) for f in e["fixtures"]
        ], where
        assert [(i.name, i.category) for i in p.objects] == [
            (f["name"], f["category"]) for f in e["objects"]
        ], where
        assert [list(a) for a in p.init] == e["init"], where
        assert [list(a) for a in p.goal] == e["goal"], where
        assert list(p.obj_of_interest) == e["obj_of_interest"], where
        assert [r.name for r in p.regions] == list(e["regions"]), where
        for r in p.regions:
            ref = e["regions"][r.name]
            assert r.target == ref["target"], (where, r.name)
            assert [list(x) for x in r.ranges] == ref.get("ranges_xmin_ymin_xmax_ymax", [])
            # the facts omit a (0, 0) yaw, LIBERO's default
            yaw = list(r.yaw_rotation) if r.yaw_rotation not in (None, (0.0, 0.0)) else None
            assert yaw == ref.get("yaw_rotation"), (where, r.name)


def test_task_order_matches_libero(bddl_dir, facts):
    task_map = _tool().read_task_map(bddl_dir)
    for e in facts:
        assert task_map[e["suite"]][e["task_id"]] == e["task_name"]
        assert instruction_from_filename(e["task_name"]) == e["instruction"]


def test_committed_layout_data_is_regenerated_exactly(bddl_dir):
    """layouts.json is what the tool makes from the installed BDDL files (no drift)."""
    committed = json.loads((ROOT / "mjx_cf/scenes/data/layouts.json").read_text())
    assert committed == json.loads(json.dumps(_tool().make_layouts(bddl_dir)))
