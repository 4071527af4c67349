"""Statistics against textbook values; tables, files, figures and the report on hand-built trials."""

import io
import json
import math
import os

import numpy as np
import pytest

from mjx_cf.metrics import (
    atomic_open,
    cf_table,
    confusion_tables,
    in_domain_table,
    mcnemar_exact,
    mcnemar_table,
    mean_of_proportions,
    paired_mcnemar,
    print_table,
    read_trials_csv,
    record_from_json,
    record_to_json,
    subgoal_table,
    summarize,
    wilson,
    wilson_interval,
    write_json,
    write_results_json,
    write_trials_csv,
)
from mjx_cf.metrics.figures import plot_grasp_heatmaps, plot_omega_curves
from mjx_cf.metrics.io import normalize_record
from mjx_cf.metrics.report import write_report

PNG = b"\x89PNG\r\n\x1a\n"


def rec(suite, task, seed, guidance="none", omega=1.0, head="l1", **kw):
    r = {
        "suite": suite,
        "task": task,
        "task_index": 0,
        "seed": seed,
        "omega": omega,
        "guidance": guidance,
        "head": head,
        "first_touched": -1,
        "first_touched_name": "",
        "faithful_grounding": False,
        "biased_grounding": False,
        "faithful_success": False,
        "biased_success": False,
        "first_touch_step": -1,
        "faithful_success_step": -1,
        "biased_success_step": -1,
        "grasp_pos": math.nan,
        "invalid": False,
    }
    r.update(kw)
    return r


def outcomes(suite, guidance, omega, field, pattern, task="t0", **kw):
    """One record per seed; ``field`` set from the 0/1 ``pattern``."""
    return [
        rec(suite, task, s, guidance, omega, **{field: bool(v)}, **kw)
        for s, v in enumerate(pattern)
    ]


# ---------------------------------------------------------------- statistics


def test_wilson_textbook_values():
    np.testing.assert_allclose(wilson_interval(8, 10), (0.4902, 0.9433), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(0, 10), (0.0, 0.2775), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(10, 10), (0.7225, 1.0), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(5, 10), (0.2366, 0.7634), atol=1e-4)
    assert wilson(8, 10).format() == "80.0% [49.0, 94.3]"
    empty = wilson(0, 0)
    assert (empty.lo, empty.hi) == (0.0, 1.0) and math.isnan(empty.p)
    assert empty.format() == "n/a"
    lo90, hi90 = wilson_interval(8, 10, confidence=0.90)
    assert 0.4902 < lo90 and hi90 < 0.9433  # narrower at lower coverage
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_interval(11, 10)


def test_mcnemar_exact_textbook_values():
    assert mcnemar_exact(10, 2) == pytest.approx(158 / 4096)  # 0.0386
    assert round(mcnemar_exact(2, 10), 4) == 0.0386
    assert mcnemar_exact(0, 5) == pytest.approx(0.0625)
    assert mcnemar_exact(3, 0) == pytest.approx(0.25)
    assert mcnemar_exact(4, 4) == 1.0
    assert mcnemar_exact(0, 0) == 1.0
    baseline = [True] * 10 + [False] * 2 + [True] * 5 + [False] * 3
    treated = [False] * 10 + [True] * 2 + [True] * 5 + [False] * 3
    t = paired_mcnemar(baseline, treated)
    assert (t.b, t.c, t.n) == (10, 2, 20)
    assert t.p_value == pytest.approx(0.03857, abs=1e-5)
    assert t.delta == pytest.approx(-0.4)


def test_mcnemar_matches_scipy_binomtest():
    stats = pytest.importorskip("scipy.stats")
    for b, c in [(1, 7), (12, 30), (25, 25), (0, 13), (40, 3)]:
        ref = stats.binomtest(min(b, c), b + c, 0.5).pvalue
        assert mcnemar_exact(b, c) == pytest.approx(ref, rel=1e-9)


def test_mean_of_proportions():
    one = mean_of_proportions([8], [10])
    assert (one.p, one.lo, one.hi) == pytest.approx((0.8, *wilson_interval(8, 10)))
    two = mean_of_proportions([8, 2], [10, 10])  # var = 2 * 0.016 / 4 -> n_eff = 31.25
    assert two.p == pytest.approx(0.5)
    assert (two.lo, two.hi) == pytest.approx(wilson_interval(15.625, 31.25))
    zeros = mean_of_proportions([0, 0], [10, 20])  # n_eff = 4 / (1/10 + 1/20)
    assert (zeros.lo, zeros.hi) == pytest.approx(wilson_interval(0, 4 / 0.15))
    assert mean_of_proportions([3, 0], [10, 0]).p == pytest.approx(0.3)  # empty stratum skipped
    assert mean_of_proportions([], []).format() == "n/a"


# ---------------------------------------------------------------- tables


def cf_records():
    sp, ob = "libero_cf_spatial", "libero_cf_object"
    r = []
    r += outcomes(sp, "none", 1.0, "faithful_grounding", [1] * 8 + [0] * 2)
    r += outcomes(ob, "none", 1.0, "faithful_grounding", [1] * 2 + [0] * 8)
    r += outcomes(sp, "tf", 1.5, "faithful_grounding", [1] * 10)
    r += outcomes(ob, "tf", 1.5, "faithful_grounding", [1] * 5 + [0] * 5)
    r.append(rec(sp, "t0", 99, "tf", 1.5, invalid=True, faithful_grounding=True))
    return r


def test_cf_table_layout_and_cells():
    t = cf_table(cf_records())
    assert t.columns[:5] == ("Head", "Metric", "Guidance", "ω", "n")
    assert t.columns[5:] == (
        "CF-Spatial Faithful",
        "CF-Spatial Biased",
        "CF-Object Faithful",
        "CF-Object Biased",
        "Average Faithful",
        "Average Biased",
    )
    rows = {(r[1], r[2]): r for r in t.rows}
    assert [(r[1], r[2]) for r in t.rows] == [
        ("Grounding", "none"),
        ("Grounding", "tf"),
        ("Success", "none"),
        ("Success", "tf"),
    ]
    none_g = rows[("Grounding", "none")]
    assert none_g[3] == "-" and none_g[4] == "20"
    assert none_g[5] == "80.0% [49.0, 94.3]"
    assert none_g[7] == wilson(2, 10).format()
    assert none_g[9] == mean_of_proportions([8, 2], [10, 10]).format()  # 50.0%
    tf_g = rows[("Grounding", "tf")]
    assert tf_g[3] == "1.5" and tf_g[4] == "20"  # the invalid trial is not counted
    assert tf_g[5] == wilson(10, 10).format()
    assert rows[("Success", "tf")][5] == "0.0% [0.0, 27.8]"
    assert any("1 invalid trial" in n for n in t.notes)


def test_omega_independent_variants_are_merged_over_omega():
    r = outcomes("libero_cf_spatial", "none", 0.0, "faithful_grounding", [1, 0, 0, 0])
    r += outcomes("libero_cf_spatial", "none", 2.0, "faithful_grounding", [1, 0, 0, 0])
    t = cf_table(r)
    assert len(t.rows) == 2 and t.rows[0][4] == "4"
    assert t.rows[0][5] == wilson(1, 4).format()


def test_in_domain_table():
    r = outcomes("libero_spatial", "none", 1.0, "faithful_success", [1, 1, 1, 0])
    r += outcomes("libero_goal", "none", 1.0, "faithful_success", [1, 0, 0, 0])
    r += cf_records()  # CF suites are not shown here
    t = in_domain_table(r)
    assert t.columns == (
        "Head",
        "Guidance",
        "ω",
        "n",
        "Spatial Success",
        "Goal Success",
        "Average Success",
    )
    assert len(t.rows) == 1
    assert t.rows[0][4:] == (
        wilson(3, 4).format(),
        wilson(1, 4).format(),
        mean_of_proportions([3, 1], [4, 4]).format(),
    )


def test_subgoal_table_counts_multi_step_trials_only():
    # LIBERO-10: two two-atom trials (one atom, then both) and a one-atom task that never counts
    r = [
        rec("libero_10", "both", 0, faithful_subgoals=1, num_subgoals=2),
        rec("libero_10", "both", 1, faithful_subgoals=2, num_subgoals=2, faithful_success=True),
        rec("libero_10", "both", 2, faithful_subgoals=0, num_subgoals=2),
        rec("libero_10", "single", 0, faithful_subgoals=1, num_subgoals=1),
        rec("libero_spatial", "t", 0, faithful_subgoals=1, num_subgoals=1),
        rec("libero_goal", "old", 0),  # written before subgoals were recorded
    ]
    t = subgoal_table(r)
    assert t.columns == (
        "Head",
        "Guidance",
        "ω",
        "n",
        "LIBERO-10 ≥1 subgoal",
        "LIBERO-10 subgoals reached",
    )
    assert t.rows == (("l1", "none", "-", "3", wilson(2, 3).format(), "50.0"),)
    entry = {e["suite"]: e for e in summarize(r)}
    assert entry["libero_10"]["faithful_subgoals"] == {"trials": 3, "reached": 3, "atoms": 6}
    assert "faithful_subgoals" not in entry["libero_spatial"]
    assert subgoal_table(r[3:]).rows == ()


def test_subgoal_fields_round_trip_through_csv(tmp_path):
    r = [
        rec("libero_10", "both", 0, faithful_subgoals=1, num_subgoals=2),
        rec("libero_goal", "o", 0),
    ]
    back = read_trials_csv(write_trials_csv(tmp_path / "t.csv", r))
    assert back[0]["faithful_subgoals"] == 1 and back[0]["num_subgoals"] == 2
    assert "num_subgoals" not in back[1]


def test_mcnemar_table_pairs_on_task_and_seed():
    sp = "libero_cf_spatial"
    base = [1] * 2 + [0] * 10 + [1] * 3 + [0] * 5  # 20 seeds
    guided = [0] * 2 + [1] * 10 + [1] * 3 + [0] * 5  # b = 2, c = 10
    r = outcomes(sp, "none", 1.0, "faithful_success", base)
    r += outcomes(sp, "tf", 1.5, "faithful_success", guided)
    r.append(rec(sp, "other_task", 0, "tf", 1.5))  # no baseline partner
    t = mcnemar_table(r, metrics=("faithful_success",))
    assert len(t.rows) == 1
    row = t.rows[0]
    assert row[:5] == ("l1", "faithful_success", "tf", "1.5", "20")
    assert row[5] == "+40.0 pp (b=2, c=10) p=0.0386"
    assert any("without a 'none' partner" in n for n in t.notes)


def test_confusion_table_cells():
    kw = {"scene": "kitchen", "target_name": "bowl"}
    r = [
        rec(
            "libero_cf_spatial",
            "t0",
            0,
            first_touched=2,
            first_touched_name="bowl",
            faithful_success=True,
            **kw,
        ),
        rec(
            "libero_cf_spatial",
            "t0",
            1,
            first_touched=2,
            first_touched_name="bowl",
            faithful_success=True,
            **kw,
        ),
        rec("libero_cf_spatial", "t0", 2, first_touched=2, first_touched_name="bowl", **kw),
        rec(
            "libero_cf_spatial",
            "t0",
            3,
            first_touched=5,
            first_touched_name="plate",
            biased_success=True,
            faithful_success=False,
            **kw,
        ),
        rec("libero_cf_spatial", "t0", 4, **kw),
        rec(
            "libero_cf_spatial",
            "t1",
            0,
            first_touched=5,
            first_touched_name="plate",
            faithful_success=True,
            scene="kitchen",
            target_name="plate",
        ),
    ]
    (t,) = confusion_tables(r)
    assert t.title.endswith("kitchen")
    assert t.columns == ("Head", "Guidance", "ω", "Instruction", "bowl", "plate", "Fail")
    assert t.rows == (
        ("l1", "none", "-", "bowl", "2/3", "1/1", "1"),
        ("l1", "none", "-", "plate", "", "1/1", ""),
    )


def test_summarize_counts():
    s = summarize(cf_records())
    entry = next(e for e in s if e["guidance"] == "none" and e["suite"] == "libero_cf_spatial")
    assert entry["omega"] is None and entry["n"] == 10
    assert entry["faithful_grounding"]["k"] == 8
    assert entry["faithful_grounding"]["lo"] == pytest.approx(0.4902, abs=1e-4)


def test_print_table_plain_and_rich():
    t = cf_table(cf_records())
    buf = io.StringIO()
    print_table(t, file=buf, use_rich=False)
    assert "80.0% [49.0, 94.3]" in buf.getvalue() and buf.getvalue().startswith(t.title)
    pytest.importorskip("rich")
    buf = io.StringIO()
    print_table(t, file=buf, use_rich=True)
    assert "Average" in buf.getvalue()


def test_missing_field_is_named():
    r = rec("libero_cf_spatial", "t0", 0)
    del r["biased_success"]
    with pytest.raises(KeyError, match="biased_success"):
        normalize_record(r, 3)


# ---------------------------------------------------------------- files


def test_trials_csv_round_trip(tmp_path):
    records = [
        rec(
            "libero_cf_spatial",
            "pick up the bowl, then place it",
            np.int64(7),
            "va",
            np.float32(1.1),
            first_touched=np.int32(3),
            first_touched_name="akita_black_bowl_1",
            faithful_grounding=np.bool_(True),
            grasp_pos=np.array([0.1, -0.2, 0.05], np.float32),
            scene="kitchen_1",
            target_name="akita_black_bowl_1",
            episode_len=220,
        ),
        rec("libero_spatial", "t", 8, invalid=True, first_touched_name=""),
    ]
    path = write_trials_csv(tmp_path / "trials.csv", records)
    back = read_trials_csv(path)
    expected = [normalize_record(r) for r in records]
    assert len(back) == 2
    for got, want in zip(back, expected, strict=True):
        assert set(got) == set(want)
        for k in want:
            if k == "grasp_pos":
                np.testing.assert_array_equal(got[k], want[k])  # NaN == NaN here
            else:
                assert got[k] == want[k] and type(got[k]) is type(want[k]), k
    assert back[0]["omega"] == float(np.float32(1.1))
    assert "episode_len" not in back[1] and back[0]["episode_len"] == 220


def test_record_json_round_trip_is_strict_json():
    r = rec("libero_cf_ood", "t", 1, grasp_pos=(0.1, 0.2, 0.3))
    r2 = rec("libero_cf_ood", "t", 2)  # NaN grasp
    for x in (r, r2):
        text = json.dumps(record_to_json(x), allow_nan=False)
        back = record_from_json(json.loads(text))
        np.testing.assert_array_equal(back["grasp_pos"], normalize_record(x)["grasp_pos"])
        assert back["seed"] == x["seed"]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    path = tmp_path / "sub" / "a.json"
    write_json(path, {"v": 1})
    with pytest.raises(RuntimeError), atomic_open(path) as f:
        f.write('{"v": 2')
        raise RuntimeError("killed mid-write")
    assert json.loads(path.read_text()) == {"v": 1}
    assert os.listdir(path.parent) == ["a.json"]  # no temp file left behind
    with pytest.raises(TypeError, match="convert it"):
        write_json(path, {"v": object()})
    assert json.loads(path.read_text()) == {"v": 1}


def test_results_json(tmp_path):
    device = {"summary": "1 x test (cpu)"}
    path = write_results_json(
        tmp_path / "results.json",
        config={"omega": [0.0, 1.5], "nan": math.nan},
        seeds=[7, 8],
        summary=summarize(cf_records()),
        device=device,
    )

    def no_nan(token):
        raise AssertionError(f"non-strict JSON token {token}")

    data = json.loads(path.read_text(), parse_constant=no_nan)
    assert data["config"] == {"omega": [0.0, 1.5], "nan": None}
    assert data["seeds"] == [7, 8] and data["device"] == device
    for pkg in ("python", "jax", "mujoco", "flax"):
        assert data["versions"][pkg]
    with pytest.raises(ValueError, match="clashes"):
        write_results_json(
            tmp_path / "r.json", config={}, seeds=0, device=device, extra={"seeds": 1}
        )


# ---------------------------------------------------------------- figures and report


def figure_records():
    r = []
    rng = np.random.default_rng(0)
    for suite in ("libero_cf_spatial", "libero_cf_long"):
        for w in (0.0, 1.0, 2.0):
            for s in range(6):
                r.append(
                    rec(
                        suite,
                        "t0",
                        s,
                        "tf",
                        w,
                        faithful_grounding=bool(s < 2 + w),
                        biased_grounding=bool(s >= 2 + w),
                        grasp_pos=tuple(rng.normal([0.1, 0.0, 0.05], 0.03)),
                    )
                )
        r += [rec(suite, "t0", s, "none", 1.0, faithful_grounding=s < 2) for s in range(6)]
    return r


def test_figures_are_pngs(tmp_path):
    paths = plot_omega_curves(figure_records(), tmp_path)
    assert [p.name for p in paths] == ["omega_l1_tf.png"]
    assert paths[0].read_bytes()[:8] == PNG
    heat, skipped = plot_grasp_heatmaps(figure_records(), tmp_path, max_figures=2)
    assert len(heat) == 2 and skipped == 4  # 2 suites x 3 omegas with grasps (none has NaN)
    assert all(p.read_bytes()[:8] == PNG for p in heat)


def test_write_report(tmp_path):
    records = figure_records() + outcomes("libero_spatial", "none", 1.0, "faithful_success", [1, 0])
    rep = write_report(
        records,
        tmp_path / "rep",
        config={"trials": 6},
        seeds=list(range(6)),
        device={"summary": "cpu"},
    )
    md = rep.markdown.read_text()
    assert "## Counterfactual suites" in md and "## In-domain suites" in md
    assert cf_table(records).to_markdown(heading="").splitlines()[0] in md
    links = [line.split("](")[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]
    assert links and all((rep.markdown.parent / link).is_file() for link in links)
    assert len(read_trials_csv(rep.trials_csv)) == len(records)
    data = json.loads(rep.results_json.read_text())
    assert data["num_trials"] == len(records) and data["config"] == {"trials": 6}
