"""The knob study's host-side parts: grid points and the table. (Its end-to-end run trains and
compiles; `python -m mjx_cf.knobs --preset tiny ...` is in docs/USAGE.md.)"""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path

import pytest

from mjx_cf import knobs
from mjx_cf.metrics import read_trials_csv
from mjx_cf.policies.config import ConfigError


def test_points_start_with_the_preset_then_points_then_the_grid():
    pts = knobs.make_points(
        "tiny", ["data.lin_demos=3 finetune_steps=7"], ["data.lout_demos=0,1", "pretrain_steps=0,5"]
    )
    assert pts[0].overrides == () and pts[0].label == "preset"
    assert pts[1].cfg.data.lin_demos == 3 and pts[1].cfg.finetune_steps == 7
    grid = [p.cfg for p in pts[2:]]
    assert [(c.data.lout_demos, c.pretrain_steps) for c in grid] == [(0, 0), (0, 5), (1, 0), (1, 5)]
    assert all(p.cfg.heads == (knobs.HEAD,) for p in pts)
    assert len({p.slug for p in pts}) == len(pts)  # each point trains into its own runs


def test_run_dirs_follow_the_resolved_config_not_the_override_text(monkeypatch):
    # a point's runs are reused only while its whole config is the same: editing the preset
    # (here: its finetune length) gives the preset point new run dirs
    before = knobs.make_points("tiny", ["pretrain_language_dropout=0.1"], [])
    monkeypatch.setitem(
        knobs.bundle.PRESETS,
        "tiny",
        dataclasses.replace(knobs.bundle.PRESETS["tiny"], finetune_steps=41),
    )
    after = knobs.make_points("tiny", ["pretrain_language_dropout=0.1"], [])
    assert [p.label for p in before] == [p.label for p in after]
    assert all(a.slug != b.slug for a, b in zip(after, before, strict=True))
    assert after[1].cfg.pretrain_language_dropout == 0.1


def test_a_committed_study_still_resolves_to_its_runs():
    """Every point of a committed knob study reads back as its stored config and run key (fields
    added to the recipe later stay out of both at their defaults), so rerunning its command
    continues it instead of retraining."""
    study = (
        Path(__file__).resolve().parent.parent / "docs/results/recovery_demos_seed101_2026-12-18"
    )
    stored = json.loads((study / "knobs.json").read_text())
    labels = [k for k in stored["points"] if k != "preset"]
    points = knobs.make_points("cpu_all_default", labels, [])
    for point in points:
        entry = stored["points"][point.label]
        assert point.record == entry["bundle_config"], point.label
        assert entry["trials"] == f"trials/{point.slug}.csv", point.label


@pytest.fixture
def stub_training(tmp_path, monkeypatch):
    """Stubs the corpora, training and export; yields the run names trained, in order."""
    trained = []

    def fake_train(out, name, *a, **k):
        trained.append(name)
        (out / "runs" / name).mkdir(parents=True, exist_ok=True)
        return out / "runs" / name

    monkeypatch.setattr(knobs, "_corpus", lambda out, data, which, log: tmp_path / which)
    monkeypatch.setattr(knobs.bundle, "_train", fake_train)
    monkeypatch.setattr(knobs.ckpt, "export_policy", lambda src, dst: dst.mkdir(parents=True))
    return trained


def test_points_that_differ_only_in_the_vla_finetune_null_share_share_one_va(
    tmp_path, stub_training
):
    pts = knobs.make_points("tiny", ["finetune_language_dropout=0.3"], [])
    paths = [knobs.train_point(tmp_path, p, log=lambda m: None) for p in pts]
    assert paths[0]["va"] == paths[1]["va"] and paths[0]["vla"] != paths[1]["vla"]
    assert paths[0]["va"].name == f"va-{pts[0].slug}"  # the preset's VA keeps its old run dir


def test_points_of_another_model_size_pretrain_their_own_base(tmp_path, stub_training):
    pts = knobs.make_points("tiny", ["d_model=48", "d_model=48 num_layers=2", "train_seed=1"], [])
    for p in pts:
        knobs.train_point(tmp_path, p, log=lambda m: None, va=False)
    pre = [n for n in stub_training if n.startswith("pre-")]
    assert len(pre) == len(set(pre)) == 4  # never a base of another size (or seed)
    c = pts[0].cfg  # the preset's base keeps the tag of the runs made before the size knob
    key = ("pretrain", c.preset, c.pretrain_steps, c.pretrain_language_dropout)
    assert pre[0] == f"pre-{knobs._hash(key)}" and pre[3] == f"pre-{knobs._hash(key + (1,))}"


def test_a_study_without_guidance_trains_no_va(tmp_path, stub_training):
    (point,) = knobs.make_points("tiny", [], [])
    paths = knobs.train_point(tmp_path, point, log=lambda m: None, va=False)
    assert set(paths) == {"vla"} and not any(n.startswith("va-") for n in stub_training)
    assert any(n.startswith("vla-") for n in stub_training)
    parse = knobs.build_parser().parse_args
    assert parse(["--out", "x", "--guidance", "none"]).guidance == ["none"]
    with pytest.raises(SystemExit):  # not a guidance the study evaluates
        parse(["--out", "x", "--guidance", "tf"])


def test_a_study_without_guidance_plans_single_branch_units_only():
    from mjx_cf.evaluate.rollout import RolloutConfig
    from mjx_cf.evaluate.sweep import bundled_path

    rcfg = lambda m: RolloutConfig(max_steps=m)  # noqa: E731
    vla, va = Path(bundled_path("vla", "l1")), Path(bundled_path("va", "l1"))
    alone = knobs.Study(["libero_spatial"], 1, [2.0], 7, rcfg, {"vla": vla}, ("none",))
    assert [(u.guidance, u.uncond) for u in alone.units] == [("none", None)]
    both = knobs.Study(["libero_spatial"], 1, [2.0], 7, rcfg, {"vla": vla, "va": va})
    assert [(u.guidance, u.uncond is not None) for u in both.units] == [
        ("none", False),
        ("va", True),
    ]


def test_a_study_keeps_every_trial_of_each_point(tmp_path, stub_training, monkeypatch):
    def trial(seed, success):
        return {
            "suite": "libero_spatial", "task": "t", "task_index": 0, "seed": seed, "omega": 1.0,
            "guidance": "none", "head": "l1", "first_touched": -1, "first_touched_name": "",
            "faithful_grounding": success, "biased_grounding": success,
            "faithful_success": success, "biased_success": success, "first_touch_step": -1,
            "faithful_success_step": -1, "biased_success_step": -1, "grasp_pos": float("nan"),
            "invalid": False,
        }  # fmt: skip

    class FakeStudy:  # the evaluation, without compiling: two trials per point
        compile_seconds = 0.0

        def __init__(self, *a, **k):
            pass

        def run(self, paths):
            return [trial(0, True), trial(1, False)], 1.0

    monkeypatch.setattr(knobs, "Study", FakeStudy)
    argv = ["--out", str(tmp_path), "--preset", "tiny", "--point", "finetune_steps=7"]
    assert knobs.main([*argv, "--suite", "libero_spatial", "--guidance", "none"]) == 0
    points = json.loads((tmp_path / "knobs.json").read_text())["points"]
    for p in points.values():
        recs = read_trials_csv(tmp_path / p["trials"])
        assert [r["seed"] for r in recs] == [0, 1] and recs[0]["faithful_success"]
        assert p["rates"][0]["faithful_success"]["k"] == sum(r["faithful_success"] for r in recs)
    assert len({p["trials"] for p in points.values()}) == 2  # one file per point
    md = (tmp_path / "knobs.md").read_text()  # read back into the per-task table
    assert "| Spatial | t | 1/2 | 1/2 |" in md and "- P1: finetune_steps=7" in md


def test_duplicate_points_run_once():
    pts = knobs.make_points("tiny", ["data.lin_demos=3", "data.lin_demos=3"], ["data.lin_demos=3"])
    assert [p.label for p in pts] == ["preset", "data.lin_demos=3"]


@pytest.mark.parametrize(
    "point, grid, match",
    [
        (["data.lin_demo=3"], [], "lin_demo"),
        ([], ["finetune_steps"], "KEY=V1,V2"),
        (["finetune_steps=0"], [], "finetune_steps >= 1"),
        (["pretrain_steps=-1"], [], "pretrain_steps >= 0"),
        (["pretrain_language_dropout=1"], [], "pretrain_language_dropout"),
        (["train_seed=-1"], [], "train_seed"),
        (["finetune_language_dropout=-0.1"], [], "finetune_language_dropout"),
    ],
)
def test_bad_points_are_named(point, grid, match):
    with pytest.raises(ConfigError, match=match):
        knobs.make_points("tiny", point, grid)


def _row(point, guidance, omega, suite, n, rates):
    return {
        "point": point, "guidance": guidance, "omega": omega, "suite": suite, "n": n,
        **{m: {"rate": r} for m, r in zip(knobs.METRICS, rates, strict=True)},
    }  # fmt: skip


def test_markdown_has_one_row_per_point_guidance_and_omega():
    rows = [
        _row("preset", "none", None, "libero_cf_spatial", 30, (0.5, 0.25, 0.1, 0.0)),
        _row("preset", "none", None, "libero_spatial", 20, (0.8, 0.8, 0.75, 0.75)),
        _row("preset", "va", 2.0, "libero_cf_spatial", 30, (0.6, 0.2, 0.2, 0.0)),
        _row("preset", "va", 2.0, "libero_spatial", 20, (0.7, 0.7, 0.65, 0.65)),
        _row("other", "none", None, "libero_spatial", 19, (0.9, 0.9, 0.9, 0.9)),  # no CF row
    ]
    text = knobs.markdown(rows, "# t")
    lines = [ln for ln in text.splitlines() if ln.startswith("| preset")]
    assert "| other | none | - | 19 |  |  |  |  | 90 |" in text  # no CF-Spatial row: empty cells
    assert lines == [
        "| preset | none | - | 30 / 20 | 50 | 25 | 10 | 0 | 75 |",
        "| preset | va | 2 | 30 / 20 | 60 | 20 | 20 | 0 | 65 |",
    ]


def _trial(task, index, suite, success, guidance="none", subgoals=None, biased=False):
    rec = {
        "suite": suite, "task": task, "task_index": index, "instruction": task.replace("_", " "),
        "guidance": guidance, "faithful_success": success, "biased_success": biased,
    }  # fmt: skip
    if subgoals is not None:
        rec.update(faithful_subgoals=subgoals, num_subgoals=2)
    return rec


def test_per_task_table_counts_each_points_no_guidance_trials():
    a = [
        _trial("put_both", 1, "libero_10", True, subgoals=2),
        _trial("put_both", 1, "libero_10", False, subgoals=1),
        _trial("book", 0, "libero_10", False),
        _trial("book", 0, "libero_10", True, guidance="va"),  # guided: not in the table
        _trial("cookie", 0, "libero_cf_spatial", False, biased=True),
    ]
    b = [
        _trial("book", 0, "libero_10", True),
        _trial("put_both", 1, "libero_10", False, subgoals=0),
    ]
    text = knobs.task_markdown({"preset": a, "data.lin_demos=3": b, "guided only": a[3:4]})
    rows = [ln for ln in text.splitlines() if ln.startswith("| ")]
    assert rows[0] == "| Suite | Task | P0 | P1 |"  # a point without unguided trials: no column
    assert rows[1:] == [  # suites in the tables' order, tasks in their suite's order
        "| CF-Spatial | cookie | 0/1 · 1 biased |  |",
        "| LIBERO-10 | book | 0/1 | 1/1 |",
        "| LIBERO-10 | put both | 1/2 · 3/4 atoms | 0/1 · 0/2 atoms |",
    ]
    assert "- P1: data.lin_demos=3" in text
    assert knobs.task_markdown({"preset": a[3:4]}) == ""


def test_markdown_shows_subgoals_where_the_rows_have_them():
    ten = _row("preset", "none", None, "libero_10", 30, (0.9, 0.9, 0.1, 0.1))
    ten["faithful_subgoals"] = {"trials": 27, "reached": 20, "atoms": 57}
    rows = [_row("preset", "none", None, "libero_spatial", 20, (1, 1, 1, 1)), ten]
    text = knobs.markdown(rows, "# t")
    assert "| Spatial success | LIBERO-10 success | LIBERO-10 subgoals reached |" in text
    assert "| preset | none | - | 20 / 30 | 100 | 10 | 35 |" in text  # 20 / 57 atoms


@pytest.mark.slow
def test_tiny_study_end_to_end_and_rerun_continues(tmp_path, capsys):
    argv = [
        "--out", str(tmp_path), "--preset", "tiny", "--point", "pretrain_steps=0 lora_steps=5",
        "--suite", "libero_spatial", "--trials", "1", "--max-steps", "12",
    ]  # fmt: skip
    assert knobs.main(argv) == 0
    first = json.loads((tmp_path / "knobs.json").read_text())
    assert list(first["points"]) == ["preset", "pretrain_steps=0 lora_steps=5"]
    # the recorded command keeps the two-override point one argument
    assert shlex.split(first["command"]) == ["python", "-m", "mjx_cf.knobs", *argv]
    for p in first["points"].values():
        trials = read_trials_csv(tmp_path / p["trials"])  # every trial of the point
        assert len(trials) == 20 and {t["guidance"] for t in trials} == {"none", "va"}
        rows = {(r["guidance"], r["suite"]): r for r in p["rates"]}
        assert set(rows) == {("none", "libero_spatial"), ("va", "libero_spatial")}
        assert all(r["n"] == 10 for r in rows.values())  # 10 tasks x 1 trial
    # no pretraining: nothing pretrained for that point, one shared base for the preset
    assert len(list((tmp_path / "runs").glob("pre-*"))) == 1
    stamps = {d.name: (d / "DONE").stat().st_mtime for d in (tmp_path / "runs").iterdir()}
    capsys.readouterr()
    assert knobs.main(argv) == 0  # a rerun trains and evaluates nothing again
    assert "evaluated" not in capsys.readouterr().out
    assert stamps == {d.name: (d / "DONE").stat().st_mtime for d in (tmp_path / "runs").iterdir()}
    assert json.loads((tmp_path / "knobs.json").read_text())["points"] == first["points"]
