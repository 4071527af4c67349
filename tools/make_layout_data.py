"""Regenerates mjx_cf/scenes/data/{layouts,categories}.json and docs/TASKS.md.

Usage:
    pip install --no-deps libero          # ships LIBERO's BDDL files; only this tool needs it
    python tools/make_layout_data.py [--objects /work/shared/reference/libero_objects.json]

* ``layouts.json``: the 40 standard LIBERO layouts (libero_spatial, libero_object, libero_goal,
  libero_10), parsed from the installed package's BDDL files in LIBERO's suite order (read from
  ``libero/libero/benchmark/libero_suite_task_map.py`` with ``ast``, without importing LIBERO).
* ``categories.json``: measured sizes and masses of every category in ``libero_objects.json``
  merged with the proxy/appearance design below (templates, colours, words), plus the LIBERO
  workspace fixtures and the OOD-pool categories that CF-OOD uses (sizes estimated).
* ``docs/TASKS.md``: ``mjx_cf.scenes.registry.render_tasks_markdown()``.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_cf.scenes.bddl import find_bddl_dir, instruction_from_filename, read_bddl  # noqa: E402

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
DATA_DIR = ROOT / "mjx_cf" / "scenes" / "data"
DEFAULT_OBJECTS = Path("/work/shared/reference/libero_objects.json")

# Very light proxies (LIBERO's bowls weigh ~6 g) make contact-rich grasps numerically unstable
# in MJX (large impulses per unit mass, jitter against the fingers); objects are floored here.
MIN_OBJECT_MASS = 0.05

# ---------------------------------------------------------------------------------------------
# Category design: template, rgb, words. Sizes/masses come from libero_objects.json unless a
# size is given here (then it is an estimate: no measured asset was available).
# rgb choices are plausible colours of the real assets, separated so that categories that share a
# layout, a template and a size are >= 0.15 apart (tests/test_registry.py checks this).

# fmt: off
DESIGN: dict[str, dict] = {
    # --- LIBERO-Spatial / -Goal
    "akita_black_bowl": dict(template="open_container", rgb=(0.12, 0.12, 0.13), words=("black bowl", "bowl", "akita black bowl")),
    "cookies": dict(template="solid", rgb=(0.80, 0.45, 0.15), words=("cookie box", "cookies", "cookies box")),
    "glazed_rim_porcelain_ramekin": dict(template="open_container", rgb=(0.85, 0.80, 0.70), words=("ramekin", "porcelain ramekin")),
    "plate": dict(template="flat", rgb=(0.97, 0.97, 0.97), words=("plate",)),
    "wooden_cabinet": dict(template="cabinet", rgb=(0.55, 0.38, 0.22), words=("wooden cabinet", "cabinet", "drawer")),
    "flat_stove": dict(template="stove", rgb=(0.25, 0.25, 0.28), words=("stove", "flat stove")),
    "wine_bottle": dict(template="solid", rgb=(0.10, 0.30, 0.15), words=("wine bottle", "bottle")),
    "wine_rack": dict(template="rack", rgb=(0.42, 0.28, 0.18), words=("rack", "wine rack")),
    # --- LIBERO-Object groceries
    "alphabet_soup": dict(template="solid", rgb=(0.86, 0.42, 0.40), words=("alphabet soup", "soup can")),
    "tomato_sauce": dict(template="solid", rgb=(0.90, 0.35, 0.12), words=("tomato sauce", "tomato sauce can")),
    "ketchup": dict(template="solid", rgb=(0.78, 0.06, 0.05), words=("ketchup", "ketchup bottle")),
    "cream_cheese": dict(template="solid", rgb=(0.55, 0.72, 0.90), words=("cream cheese", "cream cheese box")),
    "butter": dict(template="solid", rgb=(0.98, 0.88, 0.35), words=("butter", "butter box")),
    "milk": dict(template="solid", rgb=(0.92, 0.95, 1.00), words=("milk", "milk carton")),
    "orange_juice": dict(template="solid", rgb=(1.00, 0.60, 0.05), words=("orange juice", "orange juice carton")),
    "salad_dressing": dict(template="solid", rgb=(0.70, 0.78, 0.30), words=("salad dressing", "salad dressing bottle")),
    "bbq_sauce": dict(template="solid", rgb=(0.30, 0.10, 0.05), words=("bbq sauce", "barbecue sauce")),
    "chocolate_pudding": dict(template="solid", rgb=(0.60, 0.36, 0.20), words=("chocolate pudding", "pudding box")),
    "basket": dict(template="open_container", rgb=(0.72, 0.58, 0.38), words=("basket",)),
    # --- LIBERO-10
    "chefmate_8_frypan": dict(template="flat", rgb=(0.15, 0.15, 0.16), words=("frying pan", "pan")),
    "moka_pot": dict(template="solid", rgb=(0.75, 0.75, 0.78), words=("moka pot", "coffee pot")),
    "white_cabinet": dict(template="cabinet", rgb=(0.92, 0.92, 0.90), words=("cabinet", "white cabinet", "drawer")),
    "porcelain_mug": dict(template="solid", rgb=(0.96, 0.96, 0.94), words=("white mug", "porcelain mug", "mug")),
    "red_coffee_mug": dict(template="solid", rgb=(0.80, 0.12, 0.12), words=("red mug", "red coffee mug")),
    "white_yellow_mug": dict(template="solid", rgb=(0.98, 0.85, 0.45), words=("yellow and white mug", "white and yellow mug")),
    "black_book": dict(template="solid", rgb=(0.10, 0.10, 0.10), words=("book", "black book")),
    "desk_caddy": dict(template="caddy", rgb=(0.35, 0.25, 0.18), words=("caddy", "desk caddy")),
    "microwave": dict(template="microwave", rgb=(0.30, 0.30, 0.33), words=("microwave",)),
    # --- workspaces (LIBERO problem classes: table_full_size constants; the floor is a plane)
    "table": dict(template="table", rgb=(0.62, 0.48, 0.33), words=("table",), size=(1.0, 1.2, 0.05), size_source="libero_problem"),
    "kitchen_table": dict(template="table", rgb=(0.60, 0.58, 0.55), words=("table", "kitchen table"), size=(1.0, 1.2, 0.05), size_source="libero_problem"),
    "study_table": dict(template="table", rgb=(0.58, 0.42, 0.28), words=("table", "desk"), size=(1.0, 1.2, 0.05), size_source="libero_problem"),
    "living_room_table": dict(template="table", rgb=(0.40, 0.26, 0.16), words=("table", "coffee table"), size=(0.70, 1.6, 0.024), size_source="libero_problem"),
    "floor": dict(template="table", rgb=(0.70, 0.70, 0.70), words=("floor",), size=(2.0, 2.0, 0.0), size_source="estimated"),
    # --- OOD pool: registered in LIBERO, used by no standard task. Sizes are estimates modelled
    # on the measured in-domain object of the same asset family and orientation convention.
    "popcorn": dict(template="solid", rgb=(0.45, 0.25, 0.65), words=("popcorn", "popcorn box"), size=(0.066, 0.098, 0.030), mass=0.02, like="cream_cheese (HOPE box, lying flat)"),
    "mayo": dict(template="solid", rgb=(0.95, 0.92, 0.75), words=("mayo", "mayonnaise"), size=(0.056, 0.150, 0.045), mass=0.025, like="ketchup (HOPE bottle, lying)"),
    "corn": dict(template="solid", rgb=(0.20, 0.55, 0.25), words=("corn", "can of corn"), size=(0.060, 0.052, 0.060), mass=0.022, like="alphabet_soup (HOPE can)"),
    "cherries": dict(template="solid", rgb=(0.55, 0.04, 0.25), words=("cherry can", "cherries", "can of cherries"), size=(0.058, 0.066, 0.058), mass=0.024, like="tomato_sauce (HOPE can)"),
    "macaroni_and_cheese": dict(template="solid", rgb=(0.20, 0.35, 0.80), words=("macaroni and cheese", "mac and cheese box"), size=(0.060, 0.125, 0.035), mass=0.025, like="milk (HOPE box, lying)"),
    "white_bowl": dict(template="open_container", rgb=(0.95, 0.95, 0.95), words=("white bowl", "bowl"), size=(0.118, 0.118, 0.052), mass=0.01, like="akita_black_bowl (scanned bowl)"),
    "yellow_bowl": dict(template="open_container", rgb=(0.95, 0.78, 0.10), words=("yellow bowl", "bowl"), size=(0.110, 0.110, 0.050), mass=0.01, like="akita_black_bowl (scanned bowl)"),
    "red_ramekin": dict(template="open_container", rgb=(0.80, 0.16, 0.12), words=("red ramekin", "ramekin"), size=(0.089, 0.089, 0.042), mass=0.01, like="glazed_rim_porcelain_ramekin"),
    "yellow_book": dict(template="solid", rgb=(0.98, 0.82, 0.15), words=("yellow book", "book"), size=(0.029, 0.110, 0.134), mass=0.04, like="black_book"),
    "white_bottle": dict(template="solid", rgb=(0.96, 0.96, 0.96), words=("white bottle", "bottle"), size=(0.045, 0.045, 0.160), mass=0.02, like="wine_bottle (standing)"),
    "red_box": dict(template="solid", rgb=(0.85, 0.10, 0.10), words=("red box", "box"), size=(0.070, 0.070, 0.070), mass=0.02, like="a cube of alphabet_soup's footprint"),
    "libero_mug_green": dict(template="solid", rgb=(0.20, 0.65, 0.30), words=("green mug", "mug"), size=(0.123, 0.093, 0.105), mass=0.02, like="porcelain_mug"),
    "libero_mug_yellow": dict(template="solid", rgb=(0.98, 0.78, 0.10), words=("yellow mug", "mug"), size=(0.123, 0.093, 0.105), mass=0.02, like="porcelain_mug"),
}
# fmt: on


def read_task_map(bddl_dir: Path) -> dict[str, list[str]]:
    """LIBERO's suite -> ordered task names, read from libero_suite_task_map.py without importing it."""
    path = bddl_dir.parent / "benchmark" / "libero_suite_task_map.py"
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "libero_task_map" for t in node.targets
        ):
            return ast.literal_eval(node.value)
    raise RuntimeError(f"{path}: no 'libero_task_map = {{...}}' assignment found")


def make_layouts(bddl_dir: Path) -> dict:
    """Parses the 40 standard BDDL files into the layouts.json structure."""
    task_map = read_task_map(bddl_dir)
    layouts = {}
    for suite in SUITES:
        for task_id, name in enumerate(task_map[suite]):
            prob = read_bddl(bddl_dir / suite / f"{name}.bddl")
            layouts[f"{suite}/{task_id}"] = {
                "suite": suite,
                "task_id": task_id,
                "name": name,
                "language": instruction_from_filename(name),
                "bddl_language": prob.language,
                "fixtures": [{"name": i.name, "category": i.category} for i in prob.fixtures],
                "objects": [{"name": i.name, "category": i.category} for i in prob.objects],
                "regions": [
                    {
                        "name": r.name,
                        "target": r.target,
                        "ranges": [list(x) for x in r.ranges],
                        **({"yaw_rotation": list(r.yaw_rotation)} if r.yaw_rotation else {}),
                    }
                    for r in prob.regions
                ],
                "init": [list(a) for a in prob.init],
                "goal": [list(a) for a in prob.goal],
                "obj_of_interest": list(prob.obj_of_interest),
            }
    return {
        "note": (
            "Generated by tools/make_layout_data.py from the BDDL files of the PyPI 'libero' "
            "package (libero/libero/bddl_files), suite order from libero_suite_task_map.py. "
            "Region names are '<target>_<local name>' as LIBERO registers them; 'language' is "
            "the file-name prompt LIBERO sends, 'bddl_language' the (lower-cased) :language field."
        ),
        "layouts": layouts,
    }


def make_categories(layouts: dict, objects_json: Path) -> dict:
    """Merges measured sizes/masses with DESIGN; lists the OOD pool."""
    ref = json.loads(objects_json.read_text())
    used: dict[str, list[str]] = {}
    for key, lay in layouts["layouts"].items():
        for inst in lay["fixtures"] + lay["objects"]:
            used.setdefault(inst["category"], [])
            if key not in used[inst["category"]]:
                used[inst["category"]].append(key)
    cats = {}
    for name, meas in ref["objects"].items():
        if sorted(meas["used_in"]) != sorted(used.get(name, [])):
            raise RuntimeError(f"{name}: used_in differs between {objects_json} and the BDDL files")
        d = DESIGN[name]
        kind = meas["kind"]
        mass = float(meas["mass_kg"])
        cats[name] = {
            "kind": kind,
            "template": d["template"],
            "size": list(meas["collision_size_xyz_m"]),
            "mass": max(mass, MIN_OBJECT_MASS) if kind == "object" else mass,
            "rgb": list(d["rgb"]),
            "words": list(d["words"]),
            "size_source": "measured",
            "used_in": used[name],
        }
    ood_pool = sorted(set(ref["registered_object_categories"]) - set(used))
    for name, d in DESIGN.items():
        if name in cats:
            continue
        if "size" not in d:
            raise RuntimeError(f"DESIGN[{name!r}] needs a size: not measured in {objects_json}")
        is_ws = d["template"] == "table"
        if not is_ws and name not in ood_pool:
            raise RuntimeError(f"DESIGN[{name!r}]: not a workspace and not in the OOD pool")
        cats[name] = {
            "kind": "fixture" if is_ws else "object",
            "template": d["template"],
            "size": list(d["size"]),
            "mass": 100.0 if is_ws else max(d["mass"], MIN_OBJECT_MASS),
            "rgb": list(d["rgb"]),
            "words": list(d["words"]),
            "size_source": d.get("size_source", "estimated"),
            "used_in": used.get(name, []),
            **({"estimated_like": d["like"]} if "like" in d else {}),
        }
    missing = sorted(set(used) - set(cats))
    if missing:
        raise RuntimeError(f"categories used by layouts but not designed: {missing}")
    return {
        "note": (
            "Generated by tools/make_layout_data.py. size = full collision extents (m, z up); "
            "size_source 'measured' = collision_size_xyz_m of the real LIBERO assets "
            "(libero_objects.json), 'libero_problem' = LIBERO arena constant, 'estimated' = "
            "designed here after the asset named in estimated_like. mass = max(mass_kg, "
            f"{MIN_OBJECT_MASS}) for objects: very light proxies (LIBERO bowls weigh ~6 g) are "
            "numerically unstable in contact-rich grasps. rgb and words are designed here."
        ),
        "ood_pool": ood_pool,
        "categories": cats,
    }


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"wrote {path.relative_to(ROOT)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", type=Path, default=DEFAULT_OBJECTS, help="libero_objects.json")
    ap.add_argument("--bddl-dir", type=Path, default=None, help="default: the installed libero")
    args = ap.parse_args(argv)
    layouts = make_layouts(args.bddl_dir or find_bddl_dir())
    cats = make_categories(layouts, args.objects)
    _write(DATA_DIR / "layouts.json", json.dumps(layouts, indent=1) + "\n")
    _write(DATA_DIR / "categories.json", json.dumps(cats, indent=1) + "\n")
    from mjx_cf.scenes import registry  # after the data exist

    _write(ROOT / "docs" / "TASKS.md", registry.render_tasks_markdown())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
