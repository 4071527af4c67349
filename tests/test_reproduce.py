"""`python -m mjx_cf.reproduce`: the tiny preset end to end, bad input, and the metrics' own check.

Compiles are shared through module-scoped fixtures. The scripted expert runs once with its goal
row (0 = the instruction, 1 = the training task) a traced argument, so the faithful and the
language-blind expert share one compile; its records also drive the whole analysis / claims /
report stage (fast). The tiny reproduction end to end compiles two programs (the single-branch
one for none / vision_only / language_only, the two-branch guidance one): minutes on a 2-core CPU,
so its tests are `slow` (`pytest -m slow tests/test_reproduce.py`).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import re
from pathlib import Path

import jax
import numpy as np
import pytest

from mjx_cf.env.env import Env
from mjx_cf.evaluate.rollout import RolloutConfig, make_expert_rollout
from mjx_cf.evaluate.runner import make_trials, records, trial_rng
from mjx_cf.metrics.stats import McNemar
from mjx_cf.reproduce import __main__ as cli
from mjx_cf.reproduce import analysis, claims, paper, report, tuning
from mjx_cf.reproduce.experiments import FOCUSED
from mjx_cf.reproduce.presets import PRESETS, VAL_TRIAL_OFFSET
from mjx_cf.scenes.registry import get_suite

RATE = re.compile(r"^\d{1,3}\.\d% \[\d{1,3}\.\d, \d{1,3}\.\d\]$")
PAPER = re.compile(r"^\d{1,3}(\.\d+)?%?$")
PAIRED = re.compile(r"^[+-]\d+\.\d pp \(b=\d+, c=\d+\) p=\d\.\d{4}$")
BREAKDOWN = re.compile(r"^(\d+/\d+|\d+|)$")
# CF-Spatial tasks for the expert check: cookie box, ramekin and the second bowl as targets
EXPERT_TASKS = (0, 1, 6, 9, 11, 13, 14, 2)
EXPERT_STEPS = 80  # the expert finishes CF-Spatial tasks within ~55 steps


# ------------------------------------------------------------------------------- the tiny run


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "tiny"
    rc = cli.main(["--preset", "tiny", "--out", str(out)])
    return out, rc


def _check_cell(kind: str, cell: str, where: str) -> None:
    pattern = {"rate": RATE, "paper": PAPER, "paired": PAIRED}.get(kind)
    if kind == "count":
        assert cell.isdigit() and int(cell) > 0, where
    elif pattern is not None:
        assert pattern.match(cell), f"{where}: {cell!r} is not a {kind} cell"


def _check_report(out) -> None:
    """Files exist, every table parses, every measured cell is a number with an interval."""
    for name in ("REPRODUCTION.md", "results.json", "trials.csv", "validation_trials.csv"):
        assert (out / name).is_file(), name
    assert list((out / "figures" / "fig4").glob("omega_l1_va.png"))
    assert list((out / "figures" / "fig2a").glob("grasp_l1_*.png"))
    index = report.read_index(out)
    kinds = {e["kind"] for e in index}
    assert kinds == {"repro", "paired", "breakdown"}
    names = {e["name"] for e in index}
    assert {"tab1", "tab2", "tab3", "tab4", "fig4", "fig2a", "preservation"} <= names
    for entry in index:
        with open(out / "tables" / f"{entry['name']}.csv", newline="", encoding="utf-8") as f:
            header, *rows = list(csv.reader(f))
        assert rows, entry["name"]
        for row in rows:
            assert len(row) == len(header), entry["name"]
            for col, cell in zip(header, row, strict=True):
                where = f"{entry['name']}/{col}"
                if entry["kind"] == "repro":
                    _check_cell(analysis.column_kind(col), cell, where)
                elif entry["kind"] == "paired" and col not in (
                    "Head",
                    "Metric",
                    "Guidance",
                    "ω",
                    "pairs",
                ):
                    assert PAIRED.match(cell), f"{where}: {cell!r}"
                elif entry["kind"] == "breakdown" and col not in (
                    "Head",
                    "Guidance",
                    "ω",
                    "Instruction",
                ):
                    assert BREAKDOWN.match(cell), f"{where}: {cell!r}"
    # every repro table has at least one measured rate column with a paper column beside it
    for name in ("tab1", "tab2", "tab3", "tab4"):
        with open(out / "tables" / f"{name}.csv", encoding="utf-8") as f:
            header = next(csv.reader(f))
        assert any(analysis.column_kind(c) == "paper" for c in header), name
    _check_verdict_lines(out)


def _check_verdict_lines(out) -> dict:
    results = json.loads((out / "results.json").read_text())
    assert results["versions"]["jax"] and results["device"]["summary"]
    assert results["device"]["cpu"]["cpu_count"] >= 1 and "model" in results["device"]["cpu"]
    assert results["seeds"]["validation_trials"][0] > results["seeds"]["evaluation_trials"][1]
    md = (out / "REPRODUCTION.md").read_text()
    lines = [ln for ln in md.splitlines() if ln.startswith("- **")]
    assert len(lines) == len(results["claims"]) > 20
    for ln, c in zip(lines, results["claims"], strict=True):
        assert ln.startswith(f"- **{c['verdict']}** — {c['claim_id']} ")
        assert c["verdict"] in claims.VERDICTS
    # markdown tables are well formed: every row has the header's cell count
    for block in re.findall(r"(?:^\|.*\|\n)+", md, flags=re.M):
        widths = {len(re.split(r"(?<!\\)\|", ln)) for ln in block.strip().splitlines()}
        assert len(widths) == 1, block[:200]
    assert "never on the evaluation seeds" in md
    return results


@pytest.mark.slow
def test_tiny_preset_end_to_end(tiny):
    out, rc = tiny
    assert rc == 0
    _check_report(out)
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["preset"]["name"] == "tiny"
    # every bundled checkpoint it evaluated, with the checksum its weights were saved with
    assert {Path(p).name for p in results["weights"]} >= {"vla_l1", "va_l1"}
    assert all(len(w["checksum"]) == 8 for w in results["weights"].values())
    assert results["omega_selected"]["l1"] in PRESETS["tiny"].omega_grid


@pytest.mark.slow
def test_tiny_rerun_asks_for_resume_and_resume_finishes_without_running(tiny, capsys):
    out, _ = tiny
    before = sorted(p.name for p in (out / "sweeps").iterdir())
    assert cli.main(["--preset", "tiny", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert cli.main(["--preset", "tiny", "--out", str(out), "--resume"]) == 0
    assert sorted(p.name for p in (out / "sweeps").iterdir()) == before
    assert "reproduced" in capsys.readouterr().out


@pytest.mark.slow
def test_tiny_preset_for_the_flow_head_with_velocity_mixing(tmp_path):
    """`--heads flow --flow-mode velocity` end to end (~4 min here): the report is complete,
    names the mix, and every trial is a flow-head trial."""
    out = tmp_path / "flow"
    argv = ["--preset", "tiny", "--out", str(out), "--heads", "flow", "--flow-mode", "velocity"]
    assert cli.main(argv) == 0
    results = _check_verdict_lines(out)
    assert results["config"]["flow_mode"] == "velocity"
    assert results["config"]["preset"]["heads"] == ["flow"]
    assert "(`--flow-mode velocity`)" in (out / "REPRODUCTION.md").read_text()
    with open(out / "trials.csv", newline="", encoding="utf-8") as f:
        assert {r["head"] for r in csv.DictReader(f)} == {"flow"}


# ------------------------------------------------------------------------------- bad input


def test_unknown_preset_is_one_clear_error_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["--preset", "quik", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Did you mean 'quick'" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize(
    "impl,message",
    [("wrap", "Unknown --impl 'wrap'. Did you mean 'warp'")]
    + ([] if importlib.util.find_spec("warp") else [("warp", "pip install warp-lang==1.18.0")]),
)
def test_bad_impl_is_one_clear_error_and_writes_nothing(tmp_path, capsys, impl, message):
    out = tmp_path / "r"
    assert cli.main(["--preset", "tiny", "--out", str(out), "--impl", impl]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize(
    "preset,mode,message",
    [
        ("tiny", "velocty", "Unknown --flow-mode 'velocty'. Did you mean 'velocity'"),
        ("tiny", "velocity", "preset 'tiny' runs the l1 head only: drop --flow-mode, or add"),
    ],
)
def test_bad_flow_mode_is_one_clear_error_and_writes_nothing(
    tmp_path, capsys, preset, mode, message
):
    out = tmp_path / "r"
    assert cli.main(["--preset", preset, "--out", str(out), "--flow-mode", mode]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_heads_and_flow_mode_options_shape_the_run_config_and_write_nothing(tmp_path, capsys):
    from mjx_cf.reproduce import pipeline

    out = tmp_path / "r"
    preset, config, state, policies = pipeline.check_inputs(
        "tiny", out, None, False, False, "jax", "velocity", "flow"
    )
    assert preset.heads == ("flow",) and config["preset"]["heads"] == ("flow",)
    assert config["flow_mode"] == "velocity" and state == "fresh"
    assert {k[0] for k in policies} == {"flow"} and not out.exists()
    assert cli.main(["--preset", "tiny", "--out", str(out), "--heads", "l2"]) == 2
    err = capsys.readouterr().err
    assert "--heads 'l2': choose among l1, flow" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_run_made_before_the_flow_mode_option_resumes_as_final_mixing(tmp_path):
    """Runs (and their sweeps' chunk stores) stored without `flow_mode` mixed final chunks:
    they resume under the default and are refused under another mode, naming the key."""
    from mjx_cf.reproduce import pipeline
    from mjx_cf.sweep_args import SweepArgError, check_out_dir

    full = PRESETS["full"]
    old = pipeline.run_config(full, None, "warp")
    del old["flow_mode"]
    (tmp_path / "run.json").write_text(json.dumps({"config": old}))
    assert check_out_dir(tmp_path, pipeline.run_config(full, None, "warp"), True, False) == "resume"
    with pytest.raises(SweepArgError, match="flow_mode: 'final' -> 'velocity'"):
        check_out_dir(tmp_path, pipeline.run_config(full, None, "warp", "velocity"), True, False)


def test_out_dir_holding_another_run_is_refused_untouched(tmp_path, capsys):
    out = tmp_path / "r"
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"config": {"omega": [1.0], "suites": ["x"]}}))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert cli.main(["--preset", "tiny", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds a different run" in err and "--overwrite" in err and err.count("\n") == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# ------------------------------------------------------------------- the metrics' own check


@pytest.fixture(scope="module")
def expert_records():
    """Records of the scripted expert on CF-Spatial tasks, row 0 (instructed) and 1 (blind)."""
    tasks = [t for t in get_suite("libero_cf_spatial") if t.index in EXPERT_TASKS]
    (batch,) = make_trials(tasks, 1, [1.0])
    env = Env(batch.scene)
    cfg = RolloutConfig(max_steps=EXPERT_STEPS)
    index = jax.numpy.asarray([t.index for t in batch.tasks], np.int32)

    def one(ti, row):
        task = jax.tree.map(lambda x: x[ti], batch.params)
        return make_expert_rollout(env, cfg, row)(task, trial_rng(7, index[ti], 0))

    n = len(batch.tasks)
    ti = np.tile(np.arange(n, dtype=np.int32), 2)
    rows = np.repeat(np.array([0, 1], np.int32), n)
    metrics = jax.device_get(jax.jit(jax.vmap(one))(ti, rows))
    out = {}
    for row, name in ((0, "expert"), (1, "blind")):
        sel = np.arange(row * n, (row + 1) * n)
        m = jax.tree.map(lambda x, sel=sel: np.asarray(x)[sel], metrics)
        out[name] = records(batch, np.arange(n), m, {"head": "l1", "guidance": "none"})
    return out


def _measured(recs):
    return analysis.Measured(PRESETS["tiny"], tuple(recs), (), {"l1": 1.5}, {})


def _verdict(recs, claim_id):
    return next(v for v in claims.tab3_claims(_measured(recs), "l1") if v.claim_id == claim_id)


def test_language_blind_policy_grounds_at_chance_and_is_flagged(expert_records):
    blind = expert_records["blind"]  # executes the scene's training task whatever it is told
    objects = {
        t for r in get_suite("libero_cf_spatial") for t in (*r.faithful_targets, *r.biased_targets)
    }
    chance = 1 / len(objects)  # an instruction-blind choice among the instructable objects
    faithful = analysis.rate(blind, "faithful_grounding")
    biased = analysis.rate(blind, "biased_grounding")
    assert faithful.p <= chance, faithful
    assert biased.p >= 0.8 and biased.lo > 0.5, biased
    assert analysis.rate(blind, "biased_success").p >= 0.8
    # the report's counterfactual-failure claims come out reproduced for this policy
    assert _verdict(blind, "III.1").verdict == claims.REPRODUCED
    assert _verdict(blind, "III.2").verdict == claims.REPRODUCED
    row = next(
        r for r in analysis.tab3(_measured(blind)).rows if r[2] == "Grounding" and r[3] == "/"
    )
    assert row[6].startswith("0.0%") and RATE.match(row[6])


def test_scripted_expert_is_near_fully_faithful(expert_records):
    expert = expert_records["expert"]
    assert analysis.rate(expert, "faithful_grounding").p >= 0.9
    assert analysis.rate(expert, "faithful_success").p >= 0.8
    assert analysis.rate(expert, "biased_grounding").p <= 0.1
    # for a faithful policy the counterfactual-failure claim is reversed, not reproduced
    assert _verdict(expert, "III.1").verdict == claims.REVERSED


def _relabel(recs, **fields):
    return [{**r, **fields} for r in recs]


def _scripted_records(expert_records, omega):
    """(evaluation, validation) records: no guidance = the language-blind expert, every CAG
    variant at ``omega`` = the faithful expert (a perfect correction), omega 3 = blind again."""
    blind, expert = expert_records["blind"], expert_records["expert"]
    # the blind expert executes each layout's training task: in-domain success by definition
    train = _relabel(blind, suite="libero_spatial")
    for r in train:
        r["faithful_grounding"], r["faithful_success"] = r["biased_grounding"], r["biased_success"]
    recs = _relabel(blind, guidance="none") + _relabel(blind, guidance="none", suite=FOCUSED)
    recs += _relabel(train, guidance="none") + _relabel(train, guidance="vision_only")
    recs += _relabel(train, guidance="language_only", faithful_success=False)
    for g in ("tf", "dropout", "va_lora", "va"):
        recs += _relabel(expert, guidance=g, omega=omega)
    recs += _relabel(expert, guidance="va", omega=3.0) + _relabel(train, guidance="va", omega=omega)
    recs += _relabel(train, guidance="tf", omega=omega)
    val = [
        {**r, "guidance": "va", "omega": w, "seed": r["seed"] + VAL_TRIAL_OFFSET}
        for w, src in ((omega, expert), (3.0, blind))
        for r in src
    ]
    return recs, val


def test_report_stage_on_scripted_expert_records(expert_records, tmp_path):
    """Analysis, claims and report end to end on real trial records: no guidance = the
    language-blind expert, every CAG variant = the faithful expert (a perfect correction)."""
    cf = ("libero_cf_spatial",)
    recs, val = _scripted_records(expert_records, 1.5)
    omega, cands = tuning.select_omega(val, ["l1"], cf)
    assert omega == {"l1": 1.5}
    m = analysis.Measured(PRESETS["tiny"], tuple(recs), tuple(val), omega, cands)
    meta = {"checkpoints": "scripted expert", "device": "cpu", "device_info": None,
            "devices": [], "wall_s": 0.0, "command": "pytest"}  # fmt: skip
    written = report.write(m, tmp_path, meta, {"preset": PRESETS["tiny"].config()})
    _check_report(tmp_path)
    verdicts = {v.claim_id: v.verdict for v in written.verdicts}
    assert verdicts["III.1"] == claims.REPRODUCED  # the blind baseline: counterfactual failure
    assert verdicts["III.7"] == claims.REPRODUCED  # CAG-VA raises faithful grounding
    assert verdicts["III.8"] == claims.REPRODUCED  # ... and lowers biased grounding
    assert verdicts["I.2"] == claims.REPRODUCED  # L only collapses in-domain success
    assert verdicts["F2.1"] == claims.REPRODUCED  # training instruction: the training object
    assert claims.NOT_TESTED not in verdicts.values()


def test_claims_between_rows_that_are_one_policy_at_omega_1_are_not_tested(expert_records):
    """At a selected omega of 1 every CAG row is the VLA's conditional pass: claims comparing
    them with no guidance (or with each other) are "not tested", whatever the records say, so a
    "keeps in-domain success" check cannot pass by construction; the rest are still decided."""
    cf = ("libero_cf_spatial",)
    recs, val = _scripted_records(expert_records, 1.0)
    omega, cands = tuning.select_omega(val, ["l1"], cf)
    assert omega == {"l1": 1.0}
    m = analysis.Measured(PRESETS["tiny"], tuple(recs), tuple(val), omega, cands)
    verdicts = {v.claim_id: v for v in claims.evaluate_claims(m)}
    one_policy = [f"III.{k}" for k in range(3, 12)] + [f"IV.{k}" for k in range(1, 6)]
    one_policy += [f"P.{i + 1}" for i in range(len(PRESETS["tiny"].in_domain_guidance))]
    one_policy += ["VIII.1"]
    for cid in one_policy:
        assert verdicts[cid].verdict == claims.NOT_TESTED, verdicts[cid]
        assert claims.NOT_TESTED_RULE in verdicts[cid].ours
    assert verdicts["III.1"].verdict == claims.REPRODUCED  # no guidance vs itself: decided
    assert verdicts["IV.6"].verdict == claims.REVERSED  # R2 is another checkpoint: decided
    assert verdicts["F4.1"].verdict == claims.REPRODUCED  # omega 3 vs none: decided
    text = claims.tally_text(claims.tally(list(verdicts.values())))
    assert text.endswith(f"{len(one_policy)} not tested"), text


# ------------------------------------------------------------------ rules and transcription


@pytest.mark.parametrize(
    "b, c, direction, expected",
    [
        (0, 8, +1, claims.REPRODUCED),  # 8 discordant pairs all up: p = 0.0078
        (8, 0, +1, claims.REVERSED),
        (2, 3, +1, claims.NOT_REPRODUCED),
        (0, 8, -1, claims.REVERSED),
        (0, 0, +1, claims.NOT_REPRODUCED),
    ],
)
def test_paired_rule(b, c, direction, expected):
    from mjx_cf.metrics.stats import mcnemar_exact

    test = McNemar(b=b, c=c, n=20, p_value=mcnemar_exact(b, c))
    assert claims.decide_paired(test, direction) == expected


def test_level_and_no_loss_rules():
    assert claims.decide_level(19, 20, 0.5) == claims.REPRODUCED
    assert claims.decide_level(1, 20, 0.5) == claims.REVERSED
    assert claims.decide_level(10, 20, 0.5) == claims.NOT_REPRODUCED
    assert claims.decide_no_loss(McNemar(8, 0, 20, 0.0078)) == claims.REVERSED
    assert claims.decide_no_loss(McNemar(2, 2, 40, 1.0)) == claims.REPRODUCED
    assert claims.decide_no_loss(McNemar(0, 0, 5, 1.0)) == claims.NOT_REPRODUCED  # too few
    assert claims.decide_no_loss(McNemar(5, 1, 40, 0.22)) == claims.NOT_REPRODUCED  # -10 pp


def test_omega_selection_uses_validation_success_then_grounding_then_smaller_omega():
    def rec(w, fs, fg, seed):
        return {
            "suite": "libero_cf_spatial", "task": "t", "task_index": 0, "seed": seed, "omega": w,
            "guidance": "va", "head": "l1", "first_touched": 0, "first_touched_name": "x",
            "faithful_grounding": fg, "biased_grounding": False, "faithful_success": fs,
            "biased_success": False, "first_touch_step": 1, "faithful_success_step": -1,
            "biased_success_step": -1, "grasp_pos": (0.0, 0.0, 0.0), "invalid": False,
        }  # fmt: skip

    recs = [rec(1.0, True, True, 0), rec(2.0, True, True, 0), rec(3.0, False, True, 0)]
    assert tuning.select_omega(recs, ["l1"], ["libero_cf_spatial"])[0] == {"l1": 1.0}
    recs.append(rec(2.0, True, True, 1))
    recs.append(rec(1.0, False, True, 1))
    assert tuning.select_omega(recs, ["l1"], ["libero_cf_spatial"])[0] == {"l1": 2.0}


def test_paper_numbers_are_consistent_with_the_papers_averages():
    for model, rows in paper.TAB1.items():
        for g, vals in rows.items():
            mean = np.mean([vals[s] for s in analysis.PAPER_SUITES_TAB1])
            assert math.isclose(mean, vals["average"], abs_tol=0.16), (model, g)
    for model, metrics in paper.TAB3.items():
        for metric, rows in metrics.items():
            for g, vals in rows.items():
                for side in (0, 1):
                    mean = np.mean([vals[s][side] for s in analysis.PAPER_SUITES_TAB3])
                    assert math.isclose(mean, vals["average"][side], abs_tol=0.16), (
                        model,
                        metric,
                        g,
                    )
    for metric in ("grounding", "success"):
        for suite in ("libero_cf_spatial", "libero_cf_spatial_focused"):
            mean = np.mean([paper.TAB2[m][metric][suite] for m in paper.MODELS])
            assert math.isclose(mean, paper.TAB2["Avg."][metric][suite], abs_tol=0.16)
    # Tab. IV's R1 / R3 / R5 rows are pi0.5's none / TF / VA rows of Tab. III
    for metric in ("grounding", "success"):
        for g in ("none", "tf", "va"):
            for suite, v in paper.TAB4[metric][g].items():
                assert paper.TAB3["pi0.5"][metric][g][suite] == v


# ------------------------------------------------------------------------------- time budget


def test_chunk_size_minimises_padded_cost_per_chunk_overhead():
    """A bucket's chunk size: its smallest unit without a per-chunk overhead (nothing pads);
    with one, the size minimising the sum over chunks of longest trial x (size + overhead),
    checked against every size."""
    from mjx_cf.reproduce.experiments import best_chunk_size

    def units(*sizes, steps=1):
        return [np.full(n, steps) for n in sizes]

    assert best_chunk_size(units(540, 50, 50), cap=2000, overhead=0) == 50
    assert best_chunk_size(units(540, 50, 50), cap=20, overhead=0) == 20
    # 540: 3 chunks x 1,540 = 4,620; 270: 4 x 1,270 = 5,080; 50: 13 x 1,050 = 13,650
    assert best_chunk_size(units(540, 50, 50), cap=2000, overhead=1000) == 540
    # 5,000 trials under a 2,000 cap: 3 chunks, the smallest size that needs only 3
    assert best_chunk_size(units(5000), cap=2000, overhead=1000) == 1667
    # 1,000 short trials then 1,000 long ones: splitting them beats one chunk of all
    mixed = [np.r_[np.full(1000, 230), np.full(1000, 530)]]
    assert best_chunk_size(mixed, cap=2000, overhead=1000) == 1000
    us = units(11340, 1800, 750, 250, 250, steps=290) + mixed

    def cost(s):
        return sum(np.maximum.reduceat(u, np.arange(0, len(u), s)).sum() for u in us) * (s + 1000)

    assert cost(best_chunk_size(us, 2000, 1000)) == min(cost(s) for s in range(1, 2001))


def test_full_preset_pads_each_bucket_to_one_chunk_shape():
    """The GPU plan (CPU-side: no compile): one chunk shape per topology bucket, so the 2 heads
    x 2 programs x 7 buckets stay 28 programs; no chunk larger than the preset's; units smaller
    than their bucket's size pad up to it, and the plan has fewer chunks than cutting each
    bucket at its smallest unit (chunk_overhead_trials 0) gives."""
    import dataclasses

    from mjx_cf.reproduce import experiments
    from mjx_cf.reproduce.execute import _program
    from mjx_cf.reproduce.presets import get_preset

    p = get_preset("full")
    batches = experiments.canonical_batches(p)
    sizes = experiments.chunk_sizes(p, batches)
    unpadded = experiments.chunk_sizes(dataclasses.replace(p, chunk_overhead_trials=0), batches)
    assert all(1 <= s <= p.chunk_size for s in sizes)
    policies = experiments.load_policies(p, None)
    programs, chunks, chunks_unpadded, padded = set(), 0, 0, 0
    specs = (*experiments.phase1_specs(p), *experiments.phase2_specs(p, {"l1": 2, "flow": 2}))
    for spec in specs:
        for plan, per in ((sizes, "new"), (unpadded, "old")):
            ps = experiments.plan_spec(spec, p, batches, plan, policies)
            for u, cs in zip(ps.units, ps.chunk_sizes, strict=True):
                n = len(u.batch.task_index)
                assert u.num_chunks == -(-n // cs)
                if per == "new":
                    programs.add(_program(u, cs))
                    chunks += u.num_chunks
                    padded += n < cs
                else:
                    chunks_unpadded += u.num_chunks
                    assert n >= cs  # overhead 0: nothing pads
    assert len(programs) == 2 * 2 * len(batches)
    assert padded > 0 and chunks < chunks_unpadded


def test_time_budget_leaves_compiles_out_of_a_chunks_duration(monkeypatch):
    """`run_specs` stops between chunks when the next might overrun its deadline, judged by the
    longest chunk so far: a long compile before the chunks must not count as a chunk (it made
    `--max-minutes` stop after one chunk on the GPU plan), and a chunk that is long must. Distinct
    programs compile `COMPILE_WAVE` per wave, and a wave starts only if its compile (as long as
    the longest so far) and a chunk fit. On a fake clock: no sleeps, no dependence on load."""
    import dataclasses
    from types import SimpleNamespace

    from mjx_cf.reproduce import execute

    @dataclasses.dataclass
    class FakeUnit:
        first_chunk: int
        num_chunks: int
        batch: object
        head: str = "l1"
        guidance: str = "none"

    def fake_run(
        units, pending, write_chunk, cs, seed, cfg, flow_mode="final", progress=None, impl="jax",
        compiled=None, pad=False, evaluators=None,
    ):  # fmt: skip
        modes.add(flow_mode)
        now[0] += compile_s  # the wave's compiles
        if compiled is not None:
            compiled()
        for u in units:
            for c in range(u.first_chunk, u.first_chunk + u.num_chunks):
                if c in pending:
                    now[0] += chunk_s
                    write_chunk(c, [{"seed": 0}])

    written, modes = [], set()
    store = SimpleNamespace(
        pending_chunks=lambda n: list(range(n)),
        write_chunk=lambda c, recs, meta: written.append(c),
    )
    planned = [
        SimpleNamespace(
            units=[FakeUnit(0, 6, SimpleNamespace(params=None, task_index=np.arange(4)))],
            chunk_sizes=[4],
            num_chunks=6,
            spec=SimpleNamespace(name="s"),
        )
    ]
    now = [1000.0]
    monkeypatch.setattr(execute, "time", SimpleNamespace(time=lambda: now[0]))
    monkeypatch.setattr(execute.sweep_lib, "run", fake_run)
    # the next wave's compiles start ahead in threads (none here: fake_run charges them)
    monkeypatch.setattr(execute.sweep_lib, "new_evaluators", lambda *a, **k: [])
    preset = SimpleNamespace(seed=0, max_steps=10, wait_steps=1, replan=1)
    monkeypatch.setattr(execute, "rollout_config", lambda p: None)
    compile_s, chunk_s = 0.6, 0.01
    stats = execute.run_specs(planned, [store], preset, deadline=now[0] + 1.0)
    assert stats.complete and written == list(range(6))  # 0.6 s compile + 6 x 0.01 s < 1 s
    written.clear()
    compile_s, chunk_s = 0.0, 0.3
    stats = execute.run_specs(planned, [store], preset, deadline=now[0] + 1.1)
    assert not stats.complete and written == [0, 1, 2]  # at 0.9 s a fourth would end at 1.26
    # three distinct programs (three batches), one per wave: 0.4 s compile each; before the third
    # wave (at ~0.82 s) its compile would end past the deadline
    written.clear()
    monkeypatch.setattr(execute, "COMPILE_WAVE", 1)
    three = [
        SimpleNamespace(
            units=[FakeUnit(0, 1, SimpleNamespace(params=object(), task_index=np.arange(4)))],
            chunk_sizes=[4],
            num_chunks=1,
            spec=SimpleNamespace(name=f"s{i}"),
        )
        for i in range(3)
    ]
    compile_s, chunk_s = 0.4, 0.01
    stats = execute.run_specs(three, [store] * 3, preset, deadline=now[0] + 1.0)
    assert not stats.complete and written == [0, 0]  # each spec's chunk 0: two waves of three
    written.clear()
    stats = execute.run_specs(three, [store] * 3, preset, deadline=now[0] + 2.0)
    assert stats.complete and written == [0, 0, 0]
    # the run's flow mode reaches every sweep call
    assert modes == {"final"}
    modes.clear()
    execute.run_specs(three, [store] * 3, preset, flow_mode="velocity")
    assert modes == {"velocity"}


def test_the_report_header_names_the_devices_the_trials_ran_on():
    """A run finished on another machine (or re-reported on a CPU) says where its trials ran."""
    gpus = ["1 x NVIDIA H100 80GB HBM3 (gpu)", "1 x NVIDIA H200 (gpu)"]
    assert report._chunk_devices({"device": "1 x cpu (cpu)", "devices": gpus}) == (
        " (this command); the trials ran on: " + ", ".join(gpus)
    )
    assert report._chunk_devices({"device": gpus[1], "devices": gpus[1:]}) == ""
    assert report._chunk_devices({"device": gpus[1], "devices": []}) == ""


def test_the_report_says_how_the_flow_heads_branches_were_mixed():
    full, tiny = PRESETS["full"], PRESETS["tiny"]
    assert "`--flow-mode velocity`" in report._flow_mode_lines(full, {"flow_mode": "velocity"})[0]
    # a run re-reported from before the option mixed final chunks
    assert "`--flow-mode final`" in report._flow_mode_lines(full, {})[0]
    assert report._flow_mode_lines(tiny, {"flow_mode": "final"}) == []  # no flow head
