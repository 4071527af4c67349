"""Layout data, categories and the LIBERO-CF task registry."""

from __future__ import annotations

import copy
import itertools
import json
import math
import re
from pathlib import Path

import pytest

from mjx_cf.scenes import layouts as L
from mjx_cf.scenes import registry as R
from mjx_cf.scenes.__main__ import main as cli_main
from mjx_cf.scenes.bddl import instruction_from_filename

ROOT = Path(__file__).resolve().parents[1]
REF = Path("/work/shared/reference")
STANDARD = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
ALL_TASKS = [t for s in R.SUITES.values() for t in s]


def _ref(name: str):
    path = REF / name
    if not path.exists():
        pytest.skip(f"reference file {path} not available")
    return json.loads(path.read_text())


def _tid(t: R.TaskSpec) -> str:
    return f"{t.suite}/{t.index}"


# ---------------------------------------------------------------------------------------------
# layouts


def test_forty_layouts_keyed_by_suite_and_id():
    lays = L.load_layouts()
    assert list(lays) == [f"{s}/{i}" for s in STANDARD for i in range(10)]
    assert L.load_layouts() is lays  # cached


def test_layouts_match_reference_facts():
    for e in _ref("libero_layouts.json"):
        lay = L.get_layout(f"{e['suite']}/{e['task_id']}")
        assert lay.name == e["task_name"]
        assert lay.language == e["instruction"] == instruction_from_filename(lay.name)
        assert lay.bddl_language == e["bddl_language"]
        assert [(i.name, i.category) for i in lay.objects] == [
            (o["name"], o["category"]) for o in e["objects"]
        ]
        assert [(i.name, i.category) for i in lay.fixtures] == [
            (o["name"], o["category"]) for o in e["fixtures"]
        ]
        assert [list(a) for a in lay.goal] == e["goal"]
        assert [list(a) for a in lay.init] == e["init"]
        assert list(lay.obj_of_interest) == e["obj_of_interest"]
        assert list(lay.region_names) == list(e["regions"])


def test_get_layout_suggests_close_ids():
    with pytest.raises(KeyError) as e:
        L.get_layout("libero_spatail/3")
    assert isinstance(e.value, L.UnknownLayoutError)
    assert "'libero_spatial/3'" in str(e.value)


def _raw_layouts():
    return json.loads((L.DATA_DIR / "layouts.json").read_text())


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d.pop("goal"), "missing field 'goal'"),
        (lambda d: d.update(task_id="3"), "field 'task_id' must be int"),
        (lambda d: d["regions"][0].update(ranges=[[0.1, 0.2]]), "regions[0].ranges[0]: expected 4 numbers"),
        (lambda d: d["objects"][1].pop("category"), "objects[1]: missing field 'category'"),
        (lambda d: d["init"].append(["on", "ghost_1", "plate_1"]), "init: ['on', 'ghost_1'"),
        (lambda d: d["goal"].append(["on"]), "goal[1]: atom"),
        (lambda d: d.update(task_id=4), "key must be '<suite>/<task_id>'"),
    ],
)  # fmt: skip
def test_malformed_layout_data_names_the_field(mutate, needle):
    data = _raw_layouts()
    mutate(data["layouts"]["libero_spatial/3"])
    with pytest.raises(L.LayoutDataError) as e:
        L.parse_layouts(data, "layouts.json")
    msg = str(e.value).replace("('on', 'ghost_1'", "['on', 'ghost_1'")
    assert "layouts.json: layout 'libero_spatial/3'" in msg
    assert needle in msg, msg


def test_malformed_category_data_names_the_field():
    data = json.loads((L.DATA_DIR / "categories.json").read_text())
    bad = copy.deepcopy(data)
    bad["categories"]["plate"]["template"] = "cabinet"
    with pytest.raises(L.LayoutDataError, match="category 'plate': field 'template'"):
        L.parse_categories(bad, "c.json")
    bad = copy.deepcopy(data)
    bad["categories"]["plate"]["rgb"] = [1.0, 2.0, 0.0]
    with pytest.raises(L.LayoutDataError, match="category 'plate': field 'rgb'"):
        L.parse_categories(bad, "c.json")
    bad = copy.deepcopy(data)
    del bad["categories"]["cookies"]["words"]
    with pytest.raises(L.LayoutDataError, match="category 'cookies': missing field 'words'"):
        L.parse_categories(bad, "c.json")


# ---------------------------------------------------------------------------------------------
# categories

TEMPLATE = {
    "akita_black_bowl": "open_container",
    "glazed_rim_porcelain_ramekin": "open_container",
    "basket": "open_container",
    "plate": "flat",
    "cookies": "solid",
    "alphabet_soup": "solid",
    "ketchup": "solid",
    "black_book": "solid",
    "porcelain_mug": "solid",
    "wine_bottle": "solid",
    "wooden_cabinet": "cabinet",
    "white_cabinet": "cabinet",
    "flat_stove": "stove",
    "wine_rack": "rack",
    "desk_caddy": "caddy",
    "microwave": "microwave",
}


def test_categories_follow_measured_sizes_and_mass_rule():
    ref = _ref("libero_objects.json")["objects"]
    cats = L.load_categories()
    assert set(ref) <= set(cats)
    for name, meas in ref.items():
        c = cats[name]
        assert c.size == tuple(meas["collision_size_xyz_m"]), name
        assert c.kind == meas["kind"], name
        assert c.size_source == "measured"
        assert sorted(c.used_in) == sorted(meas["used_in"]), name
        want = max(meas["mass_kg"], 0.05) if c.kind == "object" else meas["mass_kg"]
        assert c.mass == pytest.approx(want), name
    for name, template in TEMPLATE.items():
        assert cats[name].template == template, name
    assert L.get_category("akita_black_bowl").shape_class == "open_container"
    assert L.get_category("wooden_cabinet").shape_class == "fixture"


def test_every_layout_category_has_a_proxy():
    cats = L.load_categories()
    for lay in L.load_layouts().values():
        for inst in lay.instances:
            assert inst.category in cats, (lay.id, inst)
            assert cats[inst.category].kind == ("fixture" if inst in lay.fixtures else "object")


def test_ood_pool_is_registered_but_unused():
    ref = _ref("libero_objects.json")
    used = {i.category for lay in L.load_layouts().values() for i in lay.instances}
    pool = set(L.ood_pool())
    assert pool == set(ref["registered_object_categories"]) - used
    assert not pool & used
    for c in L.load_categories().values():
        assert c.ood == (c.name in pool), c.name
        if c.ood:
            assert c.size_source == "estimated" and c.kind == "object"


def test_get_category_suggests():
    with pytest.raises(L.UnknownCategoryError, match="'ketchup'"):
        L.get_category("ketchupp")


def _similar(a: L.Category, b: L.Category) -> bool:
    """Same proxy template and sizes within 2 cm on every axis: only colour can tell them apart."""
    return (
        a.template == b.template
        and max(abs(x - y) for x, y in zip(a.size, b.size, strict=True)) <= 0.02
    )


@pytest.mark.parametrize("task", ALL_TASKS, ids=_tid)
def test_categories_in_a_scene_are_distinguishable(task):
    cats = L.load_categories()
    names = sorted({i.category for i in R.task_instances(task)})
    for a, b in itertools.combinations(names, 2):
        if _similar(cats[a], cats[b]):
            assert math.dist(cats[a].rgb, cats[b].rgb) >= 0.15, (a, b)


def test_distinguishability_rule_catches_a_clash():
    cats = L.load_categories()
    assert _similar(cats["milk"], cats["orange_juice"])  # identical cartons
    assert math.dist(cats["milk"].rgb, cats["orange_juice"].rgb) >= 0.15


# ---------------------------------------------------------------------------------------------
# registry structure


def test_suite_counts_and_horizons():
    want = {
        "libero_cf_spatial": (15, 220),
        "libero_cf_spatial_focused": (15, 220),
        "libero_cf_object": (10, 280),
        "libero_cf_long": (10, 500),
        "libero_cf_ood": (15, 220),
        "libero_spatial": (10, 220),
        "libero_object": (10, 280),
        "libero_goal": (10, 300),
        "libero_10": (10, 520),
    }
    assert R.list_suites() == tuple(want)
    for suite, (n, steps) in want.items():
        tasks = R.get_suite(suite)
        assert len(tasks) == n
        assert [t.index for t in tasks] == list(range(n))
        assert all(t.max_steps == steps and t.suite == suite for t in tasks)
    for alias, canon in R.ALIASES.items():
        assert R.get_suite(alias) is R.get_suite(canon)


def test_registry_is_a_pure_function_of_the_layouts():
    assert R.build_suites(L.load_layouts()) == dict(R.SUITES)


@pytest.mark.parametrize("task", ALL_TASKS, ids=_tid)
def test_predicates_name_what_exists_in_the_scene(task):
    lay = L.get_layout(task.layout)
    names = {i.name for i in R.task_instances(task)}
    regions = {r.name: r.target for r in lay.regions}
    assert task.faithful
    for p in task.faithful + task.biased:
        assert p.op in R.OPS and len(p.args) == R.OPS[p.op]
        for arg in p.args:
            assert arg in names or (arg in regions and regions[arg] in names), (str(p), arg)
    for atom in R.task_init(task):
        for arg in atom[1:]:
            assert arg in names or arg in regions, atom
    for p, t in ((task.faithful, task.faithful_targets), (task.biased, task.biased_targets)):
        subjects = [regions.get(x.args[0], x.args[0]) for x in p]
        assert list(t) == list(dict.fromkeys(subjects))
        assert set(t) <= names
    assert len(names) <= 10  # DESIGN.md: NUM_TOKENS = 10 object/fixture tokens


@pytest.mark.parametrize("task", ALL_TASKS, ids=_tid)
def test_instruction_is_the_file_name_prompt(task):
    assert task.instruction == instruction_from_filename(task.name)
    if task.suite in R.CF_SUITES:
        assert task.name.startswith(f"{task.index:02d}-")
        assert task.name == f"{task.index:02d}-" + task.instruction.replace(" ", "_")
    else:
        assert task.name == L.get_layout(task.layout).name


def test_in_domain_suites_are_libero_goals():
    for suite in R.IN_DOMAIN_SUITES:
        for t in R.get_suite(suite):
            lay = L.get_layout(t.layout)
            assert t.layout == f"{suite}/{t.index}"
            assert t.faithful == t.biased
            assert [(p.op, *p.args) for p in t.faithful] == [tuple(a) for a in lay.goal]
            assert t.instruction == lay.language
    assert R.in_domain_tasks("libero_spatial/3") == (R.get_task("libero_spatial", 3),)
    with pytest.raises(L.UnknownLayoutError, match="libero_goal/3"):
        R.in_domain_tasks("libero_gaol/3")


# ---------------------------------------------------------------------------------------------
# lookups and errors


def test_get_task_by_index_name_and_instruction():
    t = R.get_task("cf_spatial", 0)
    assert R.get_task("libero_cf_spatial", t.name) is t
    assert R.get_task("cf_long", "put the white mug in the microwave and close it").index == 9
    with pytest.raises(R.UnknownTaskError, match="shared by tasks"):
        R.get_task("cf_spatial", "pick up the cookie box and place it on the plate")
    with pytest.raises(R.UnknownTaskError, match="out of range"):
        R.get_task("cf_object", 10)


def test_typos_get_close_match_suggestions():
    with pytest.raises(KeyError) as e:
        R.get_suite("cf_spatail")
    assert isinstance(e.value, R.UnknownSuiteError)
    assert "'cf_spatial'" in str(e.value)
    with pytest.raises(KeyError) as e:
        R.get_task("libero_cf_long", "03-put_the_wine_bottle_in_the_bottom_drawer_of_the_cabinet")
    assert isinstance(e.value, R.UnknownTaskError)
    assert "'03-put_the_wine_bottle_in_the_bottom_drawer_of_the_cabinet_and_close_it'" in str(
        e.value
    )


def test_predicate_validates_arity_and_op():
    with pytest.raises(ValueError, match="takes 2 args"):
        R.Predicate("on", ("plate_1",))
    with pytest.raises(ValueError, match="unknown predicate op"):
        R.Predicate("stack", ("a", "b"))
    assert str(R.Predicate("on", ("cookies_1", "plate_1"))) == "(on cookies_1 plate_1)"


# ---------------------------------------------------------------------------------------------
# CF-Spatial / CF-Focused: upstream labels and feasibility

SUBJECTS = {
    "cookies_1": (0, 2, 3, 7, 8),
    "glazed_rim_porcelain_ramekin_1": (1, 4, 5, 10, 14),
    "akita_black_bowl_2": (6, 9, 11, 12, 13),
}
# Where a bowl must be for a phrase to be true (test-side table, independent of the registry).
PHRASE_TRUE = {
    "on the stove": ("on", "flat_stove_1_cook_region"),
    "on the cookie box": ("on", "cookies_1"),
    "on the ramekin": ("on", "glazed_rim_porcelain_ramekin_1"),
    "next to the ramekin": ("on", "main_table_next_to_ramekin_region"),
    "next to the cookie box": ("on", "main_table_next_to_box_region"),
    "next to the plate": ("on", "main_table_next_to_plate_region"),
    "on the wooden cabinet": ("on", "wooden_cabinet_1_top_side"),
    "from table center": ("on", "main_table_table_center"),
    "between the plate and the ramekin": ("on", "main_table_between_plate_ramekin_region"),
    "in the top drawer of the wooden cabinet": ("in", "wooden_cabinet_1_top_region"),
}


def test_cf_spatial_labels_match_upstream_facts():
    tasks = R.get_suite("cf_spatial")
    t0 = tasks[0]
    assert t0.instruction == "pick up the cookie box and place it on the plate"
    assert [str(p) for p in t0.faithful] == ["(on cookies_1 plate_1)"]
    for subject, ids in SUBJECTS.items():
        for i in ids:
            assert tasks[i].faithful == (R.Predicate("on", (subject, "plate_1")),), i
            assert tasks[i].faithful_targets == (subject,)
    for t in tasks:
        assert t.biased == (R.Predicate("on", ("akita_black_bowl_1", "plate_1")),)
        assert t.biased_targets == ("akita_black_bowl_1",)
        assert t.layout.startswith("libero_spatial/")
        assert not t.removed_objects and not t.added_objects
    assert len({t.layout for t in tasks}) == 10  # every LIBERO-Spatial layout is used


def test_cf_spatial_second_bowl_phrase_is_true_and_unique():
    for t in R.get_suite("cf_spatial"):
        if t.faithful_targets != ("akita_black_bowl_2",):
            continue
        m = re.fullmatch(r"pick up the black bowl (.+) and place it on the plate", t.instruction)
        assert m, t.instruction
        op, where = PHRASE_TRUE[m.group(1)]
        init = R.task_init(t)
        assert (op, "akita_black_bowl_2", where) in init, (t.index, m.group(1))
        assert (op, "akita_black_bowl_1", where) not in init, (t.index, "ambiguous phrase")


def _supports(init, name):
    return [a for a in init if a[0] in ("on", "in") and len(a) == 3 and a[2] == name]


@pytest.mark.parametrize("task", [t for t in ALL_TASKS if t.suite in R.CF_SUITES], ids=_tid)
def test_cf_subjects_are_free_and_not_in_a_drawer(task):
    init = R.task_init(task)
    lay = L.get_layout(task.layout)
    objects = {i.name for i in R.task_instances(task)} - {i.name for i in lay.fixtures}
    for p in task.faithful:
        subject = p.args[0]
        if subject not in objects:
            continue  # fixture / region subject (turn on the stove, close the drawer)
        assert not _supports(init, subject), (subject, "has something on it")
        placed = [a for a in init if a[0] in ("on", "in") and a[1] == subject]
        assert len(placed) == 1 and placed[0][0] == "on", (subject, placed)
        if p.op == "on" and p.args[1] in objects:  # receptacle object (a plate) must be free
            assert not _supports(init, p.args[1]), (p.args[1], "is occupied")


def test_cf_focused_removes_training_objects():
    spatial, focused = R.get_suite("cf_spatial"), R.get_suite("cf_focused")
    for s, f in zip(spatial, focused, strict=True):
        assert (f.name, f.instruction, f.faithful, f.layout) == (
            s.name,
            s.instruction,
            s.faithful,
            s.layout,
        )
        assert f.removed_objects == ("akita_black_bowl_1",)
        assert f.biased == () and f.biased_targets == ()
        names = {i.name for i in R.task_instances(f)}
        assert "akita_black_bowl_1" not in names and "akita_black_bowl_2" in names
        assert all("akita_black_bowl_1" not in a for a in R.task_init(f))
        # nothing rested on the removed bowl
        assert not _supports(L.get_layout(f.layout).init, "akita_black_bowl_1")


# ---------------------------------------------------------------------------------------------
# CF-Object / CF-Long / CF-OOD


def test_cf_object_targets_another_grocery_of_the_layout():
    tasks = R.get_suite("cf_object")
    cats = L.load_categories()
    for t in tasks:
        lay = L.get_layout(t.layout)
        assert t.layout == f"libero_object/{t.index}"
        (p,) = t.faithful
        subject = p.args[0]
        assert p == R.Predicate("in", (subject, "basket_1_contain_region"))
        assert subject in {o.name for o in lay.objects}
        assert subject not in lay.obj_of_interest  # not the layout's own target
        word = cats[lay.category_of(subject)].words[0]
        assert t.instruction == f"pick up the {word} and place it in the basket"
        assert [(q.op, *q.args) for q in t.biased] == [tuple(a) for a in lay.goal]
    assert len({t.faithful_targets for t in tasks}) == 10


def test_cf_long_has_two_steps_and_a_new_target():
    for t in R.get_suite("cf_long"):
        lay = L.get_layout(t.layout)
        assert t.layout.startswith("libero_10/")
        assert len(t.faithful) >= 2
        assert [(q.op, *q.args) for q in t.biased] == [tuple(a) for a in lay.goal]
        assert set(t.faithful) - set(t.biased), t.instruction  # a new goal condition
        background = {o.name for o in lay.objects} - set(t.biased_targets)
        if background:  # a new target object whenever the layout has one
            assert set(t.faithful_targets) & background, t.instruction
        else:  # libero_10/8 holds only the two moka pots and the stove
            assert t.layout == "libero_10/8"
    assert sorted(int(t.layout.split("/")[1]) for t in R.get_suite("cf_long")) == list(range(10))


def _centre(lay: L.Layout, region: str):
    r = {x.name: x for x in lay.regions}.get(region)
    if r is None or not r.ranges:
        return None
    x0, y0, x1, y1 = r.ranges[0]
    return ((x0 + x1) / 2, (y0 + y1) / 2)


def _radius(cat: str) -> float:
    return max(L.get_category(cat).size[:2]) / 2


def test_cf_ood_adds_one_unseen_object_with_room_for_it():
    tasks = R.get_suite("cf_ood")
    pool = set(L.ood_pool())
    assert {t.layout.split("/")[0] for t in tasks} == set(STANDARD)
    for t in tasks:
        lay = L.get_layout(t.layout)
        ((name, cat, placement),) = t.added_objects
        assert cat in pool and L.get_category(cat).ood
        assert name not in lay.instance_names
        assert t.faithful_targets == (name,)
        assert [(q.op, *q.args) for q in t.biased] == [tuple(a) for a in lay.goal]
        words = L.get_category(cat).words[0]
        assert f" the {words} " in f" {t.instruction} "
        used_regions = {a[2] for a in lay.init if len(a) == 3}
        goal_names = {x for a in lay.goal for x in a[1:]}
        if placement.startswith("replaces:"):
            old = placement.removeprefix("replaces:")
            assert old in {o.name for o in lay.objects} and old not in goal_names
            assert not _supports(lay.init, old)
            home = lay.placement_of(old)[2]
            if _radius(cat) <= _radius(lay.category_of(old)):
                continue  # no larger than what LIBERO placed there: LIBERO's spacing holds
        else:
            assert placement in lay.region_names and placement not in used_regions
            assert placement not in goal_names
            home = placement
        c = _centre(lay, home)
        assert c is not None, home
        # footprint circles (half the larger extent) of the new object and of every other
        # table-placed instance do not overlap at the region centres
        inst = {i.name: i.category for i in R.task_instances(t)}
        for atom in R.task_init(t):
            if atom[0] not in ("on", "in") or atom[1] == name:
                continue
            other = _centre(lay, atom[2])
            if other is not None:
                assert math.dist(c, other) >= _radius(cat) + _radius(inst[atom[1]]), (t.index, atom)


# ---------------------------------------------------------------------------------------------
# docs and CLI


def test_tasks_md_is_generated():
    assert (ROOT / "docs/TASKS.md").read_text() == R.render_tasks_markdown()


def test_cli_list_and_errors(capsys):
    assert cli_main(["list", "cf_long"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("libero_cf_long: 10 tasks, max 500 steps")
    assert "put the white mug in the microwave and close it" in out
    assert "biased:   (in white_yellow_mug_1 microwave_1_heating_region)" in out
    assert cli_main(["list", "cf_spatail"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'cf_spatial'" in err[0]
    assert cli_main(["list"]) == 0
    out = capsys.readouterr().out
    assert all(s in out for s in R.list_suites())
    assert cli_main(["list", "cf_long", "libero_10"]) == 0  # several suites, in the order named
    heads = [
        ln.split(":")[0] for ln in capsys.readouterr().out.splitlines() if " tasks, max " in ln
    ]
    assert heads == ["libero_cf_long", "libero_10"]
