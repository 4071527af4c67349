"""The demonstration corpora's host-side design: which tasks, buckets and episode lengths they
span, the randomized pretraining family (language is the only cue) and the concatenation of
per-bucket parts. (Generating demos compiles the expert; that runs in `python -m mjx_cf.bundle`.)"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from mjx_cf.data import demos
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.randomize import RandomConfig, random_task
from mjx_cf.scenes.registry import IN_DOMAIN_SUITES, get_suite


def test_finetune_corpus_covers_every_in_domain_task_once():
    cfg = demos.DataConfig(lin_demos=7)
    groups = demos.corpus_tasks(cfg, "finetune")
    names = [(t.suite, t.index) for g in groups for t in g.tasks]
    want = [(t.suite, t.index) for s in IN_DOMAIN_SUITES for t in get_suite(s)]
    assert sorted(names) == sorted(want) and len(names) == len(set(names)) == 40
    assert all(d == 7 for g in groups for d in g.demos)
    for g in groups:  # every task fits its group's bucket and episode length
        assert all(C.bucket_key(t).fixtures == g.key.fixtures for t in g.tasks)
        assert {demos.episode_steps(cfg, t) for t in g.tasks} == {g.steps}
    assert {g.steps for g in groups} == {cfg.episode_steps, cfg.long_episode_steps}
    assert all(
        t.suite == "libero_10" for g in groups if g.steps == cfg.long_episode_steps for t in g.tasks
    )


def test_lout_demos_add_the_counterfactual_tasks_only_when_asked():
    base = demos.DataConfig()
    n0 = sum(len(g.tasks) for g in demos.corpus_tasks(base, "finetune"))
    cfg = dataclasses.replace(base, lout_demos=1, cf_suites=("libero_cf_spatial",))
    groups = demos.corpus_tasks(cfg, "finetune")
    cf = [
        (t, d)
        for g in groups
        for t, d in zip(g.tasks, g.demos, strict=True)
        if t.suite == "libero_cf_spatial"
    ]
    assert sum(len(g.tasks) for g in groups) == n0 + 15 and len(cf) == 15
    assert all(d == 1 for _, d in cf)


def test_pretrain_tasks_split_over_the_base_layouts_and_ground_language():
    cfg = demos.DataConfig(pretrain_tasks=30)
    groups = demos.corpus_tasks(cfg, "pretrain")
    assert len(groups) == len(cfg.pretrain_layouts)
    assert sum(len(g.tasks) for g in groups) == 30
    assert sorted(len(g.tasks) for g in groups) == [7, 7, 8, 8]
    idx = [t.index for g in groups for t in g.tasks]
    assert idx == list(range(30))  # unique names across groups
    for g in groups:
        for t, lay in zip(g.tasks, g.layouts, strict=True):
            # the target is drawn independently of the scene: faithful == biased, and it is named
            assert t.faithful == t.biased and t.faithful_targets[0] in {o.name for o in lay.objects}
            assert C.bucket_key(t, lay).fixtures == g.key.fixtures


def test_basket_scenes_give_in_tasks():
    key = demos.pretrain_bucket(C.bucket_key(get_suite("libero_object")[0]))
    rng = np.random.default_rng(0)
    tasks = [random_task(key, rng, i, base_layout="libero_object/0")[0] for i in range(30)]
    into = [t for t in tasks if t.faithful[0].op == "in"]
    assert into and all(" in the basket" in t.instruction for t in into)
    assert all(" on the " in t.instruction for t in tasks if t.faithful[0].op == "on")


def test_articulated_pretraining_tasks_operate_the_base_layouts_fixtures():
    key = demos.pretrain_bucket(C.bucket_key(get_suite("libero_goal")[0]))
    rng = np.random.default_rng(0)
    cfg = RandomConfig(p_articulated=1.0)
    pairs = [random_task(key, rng, i, cfg, base_layout="libero_goal/0") for i in range(40)]
    seen = set()
    for t, lay in pairs:
        (goal,) = t.faithful
        seen.add(goal.op)
        art = goal.args[0]
        start = [a for a in lay.init if a[0] in ("open", "turnon")]  # iff it is to be undone
        assert start == (
            [("open" if goal.op == "close" else "turnon", art)]
            if goal.op in ("close", "turnoff")
            else []
        )
        owner = "flat_stove_1" if "stove" in art else "wooden_cabinet_1"
        assert t.faithful_targets == (owner,) and lay.obj_of_interest == (owner,)
        level = art.rsplit("_", 2)[-2]
        words = {"open": f"open the {level} drawer", "close": f"close the {level} drawer"}
        words |= {"turnon": "turn on the stove", "turnoff": "turn off the stove"}
        assert t.instruction.startswith(words[goal.op]), t.instruction
        assert C.bucket_key(t, lay).fixtures == key.fixtures
    assert seen == {"open", "close", "turnon", "turnoff"}
    # a bucket without articulations falls back to pick-and-place
    obj = demos.pretrain_bucket(C.bucket_key(get_suite("libero_object")[0]))
    t, _ = random_task(obj, rng, 0, cfg, base_layout="libero_object/0")
    assert t.faithful[0].op in ("on", "in")
    with pytest.raises(ValueError, match="p_articulated"):
        RandomConfig(p_articulated=1.5)


def test_articulated_share_zero_keeps_the_corpora():
    """p_articulated = 0 draws nothing more: every corpus before the knob keeps its tag."""
    cfg = demos.DataConfig(pretrain_tasks=16)
    on = dataclasses.replace(cfg, randomize=RandomConfig(p_articulated=0.5))
    assert demos.corpus_tag(cfg, "pretrain") != demos.corpus_tag(on, "pretrain")
    assert demos.corpus_tag(cfg, "finetune") == demos.corpus_tag(on, "finetune")
    old = demos.corpus_tasks(cfg, "pretrain")
    assert demos.corpus_tasks(dataclasses.replace(cfg, randomize=RandomConfig()), "pretrain") == old


def test_bad_pretrain_layout_is_named():
    with pytest.raises(ValueError, match="no in-domain task"):
        demos.corpus_tasks(demos.DataConfig(pretrain_layouts=("libero_spatial/99",)), "pretrain")
    with pytest.raises(ValueError, match="empty"):
        demos.corpus_tasks(demos.DataConfig(pretrain_layouts=()), "pretrain")


def test_concat_offsets_episodes_and_task_ids():
    def part(eps, tids):
        return {
            "episode": np.asarray(eps, np.int32),
            "task_id": np.asarray(tids, np.int32),
            "x": np.arange(len(eps)),
        }

    a = part([0, 0, 1], [0, 0, 1])  # 3 tasks, the last had no kept episode
    empty = {
        "episode": np.zeros(0, np.int32),
        "task_id": np.zeros(0, np.int32),
        "x": np.zeros(0, np.int64),
    }
    b = part([0, 1], [1, 0])
    out = demos._concat([a, empty, b], [3, 2, 2])
    np.testing.assert_array_equal(out["episode"], [0, 0, 1, 2, 3])
    np.testing.assert_array_equal(out["task_id"], [0, 0, 1, 6, 5])
    np.testing.assert_array_equal(out["x"], [0, 1, 2, 0, 1])


def test_overrides_parse_tuples():
    cfg = demos.apply_overrides(
        demos.DataConfig(), ["layout_suites=libero_spatial,libero_goal", "lin_demos=3"]
    )
    assert cfg.layout_suites == ("libero_spatial", "libero_goal") and cfg.lin_demos == 3


def test_corpus_tags_follow_content_not_the_other_corpus_knobs(monkeypatch):
    base = demos.DataConfig()
    more_lin = dataclasses.replace(base, lin_demos=base.lin_demos + 1)
    more_pre = dataclasses.replace(base, pretrain_tasks=base.pretrain_tasks + 4)
    # a finetune knob leaves the pretraining corpus (and its cached groups) alone, and vice versa
    assert demos.corpus_tag(more_lin, "pretrain") == demos.corpus_tag(base, "pretrain")
    assert demos.corpus_tag(more_lin, "finetune") != demos.corpus_tag(base, "finetune")
    assert demos.corpus_tag(more_pre, "finetune") == demos.corpus_tag(base, "finetune")
    assert demos.corpus_tag(more_pre, "pretrain") != demos.corpus_tag(base, "pretrain")
    # ... except where the finetune corpus mixes pretraining demos in
    mix = dataclasses.replace(base, finetune_mix_pretrain=0.25)
    mix_pre = dataclasses.replace(more_pre, finetune_mix_pretrain=0.25)
    assert demos.corpus_tag(mix, "finetune") != demos.corpus_tag(base, "finetune")
    assert demos.corpus_tag(mix_pre, "finetune") != demos.corpus_tag(mix, "finetune")
    # the expert-episode settings change every demo
    noisy = dataclasses.replace(base, action_noise=0.2)
    assert all(
        demos.corpus_tag(noisy, c) != demos.corpus_tag(base, c) for c in ("pretrain", "finetune")
    )
    # ... and so does another revision of the expert: its cached demos are not reused
    tags = {c: demos.corpus_tag(base, c) for c in ("pretrain", "finetune")}
    monkeypatch.setattr(demos.expert_lib, "REVISION", demos.expert_lib.REVISION + 1)
    assert all(demos.corpus_tag(base, c) != t for c, t in tags.items())


def test_tasks_whose_expert_rarely_finishes_in_time_are_named():
    cfg = demos.DataConfig(episode_steps=70, long_episode_steps=200)
    tasks = tuple(get_suite("libero_goal")[:3])
    group = demos.Group(C.bucket_key(tasks[0]), tasks, (None,) * 3, (10, 10, 2), steps=70)
    lines = demos.starved_tasks(group, np.array([10, 2, 0]), cfg)
    assert len(lines) == 1  # 10/10 is fine; 0/2 is too few demos to judge
    assert repr(tasks[1].instruction) in lines[0] and "2/10" in lines[0]
    assert "raise data.episode_steps" in lines[0]
    long = dataclasses.replace(group, steps=200)
    assert "raise data.long_episode_steps" in demos.starved_tasks(long, np.array([5, 4, 0]), cfg)[0]
    assert "action_noise" not in lines[0]
    noisy = dataclasses.replace(cfg, action_noise=0.2)  # a noisier expert: name that knob too
    (line,) = demos.starved_tasks(group, np.array([10, 2, 0]), noisy)
    assert "or lower data.action_noise (now 0.2, default 0.1)" in line
    # recovery demos: episodes the policy finished before the takeover are not the expert's misses
    (line,) = demos.starved_tasks(group, np.array([2, 2, 0]), cfg, np.array([8, 3, 0]))
    assert repr(tasks[1].instruction) in line and "2/7 expert episodes" in line
    assert "3 more the policy finished before the expert took over" in line


def test_an_episode_the_policy_finished_before_the_takeover_is_counted_not_kept():
    assert demos.episode_outcome(True, 30, 0) == "kept"  # a demo: recorded from step 0
    assert demos.episode_outcome(True, 30, 30) == "kept"  # the goal first holds at the takeover
    assert demos.episode_outcome(True, 29, 30) == "policy_done"
    assert demos.episode_outcome(False, -1, 0) == "failed"
    assert demos.episode_outcome(False, -1, 30) == "failed"


def test_takeover_ranges_parse_and_bad_ones_name_the_fix():
    assert demos.parse_takeover("0.1:0.6") == (0.1, 0.6)
    assert demos.parse_takeover("0:0") == (0.0, 0.0)
    for bad in ("0.6", "a:b", "0.7:0.2", "0.1:1.0", "-0.1:0.5"):
        with pytest.raises(ValueError, match=r"e\.g\. 0\.1:0\.6"):
            demos.parse_takeover(bad)


def test_the_recovery_cli_refuses_bad_input_before_any_rollout(tmp_path, capsys):
    from mjx_cf.data.__main__ import main

    with pytest.raises(SystemExit):
        main(["recovery", "--out", str(tmp_path / "r")])  # no --policy
    assert "recovery needs --policy" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["finetune", "--out", str(tmp_path / "f"), "--base", "x"])
    assert "recovery options" in capsys.readouterr().err
    (tmp_path / "taken").mkdir()
    args = ["recovery", "--out", str(tmp_path / "taken"), "--policy", str(tmp_path / "none")]
    assert main(args) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err
    args = ["recovery", "--out", str(tmp_path / "r"), "--policy", str(tmp_path / "none")]
    assert main(args) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    assert main([*args, "--base", str(tmp_path / "nobase")]) == 2
    assert "is not a dataset" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]  # nothing written


def test_recovery_corpus_appends_to_its_base_and_records_the_policy(tmp_path, monkeypatch):
    from mjx_cf.evaluate.sweep import bundled_path
    from mjx_cf.policies import checkpoint as ckpt
    from mjx_cf.policies import dataset as ds

    base_arrays, base_manifest = ds.make_synthetic_dataset(0, 40)
    ds.save_dataset(tmp_path / "base", base_arrays, base_manifest)
    seen = []

    def fake_generate(
        scene, tasks, demos_per_task, cfg, layouts, stream, progress, steps, takeover
    ):
        # one episode of 3 steps per task, as `generate` returns successful ones
        seen.append((len(tasks), cfg.batch, stream, steps, takeover.lo, takeover.hi))
        n = 3 * len(tasks)
        arr, _ = ds.make_synthetic_dataset(1, n)
        arr["episode"] = np.repeat(np.arange(len(tasks), dtype=np.int32), 3)
        arr["task_id"] = arr["episode"].copy()
        return {**arr, "kept_per_task": np.ones(len(tasks), np.int64)}

    monkeypatch.setattr(demos, "generate", fake_generate)
    monkeypatch.setattr(C, "build_scene", lambda key: key)
    cfg = demos.DataConfig(layout_suites=("libero_10",), lin_demos=20, batch=50)
    policy = bundled_path("vla", "l1")
    path, summary = demos.build_recovery(cfg, policy, tmp_path / "r", (0.1, 0.5), tmp_path / "base")
    groups = demos.corpus_tasks(cfg, "finetune")
    # one call per group, batch = its episodes (<= cfg.batch), takeover steps from the fractions
    assert seen == [
        (len(g.tasks), min(50, sum(g.demos)), demos.RECOVERY_STREAM, g.steps,
         int(0.1 * g.steps), int(0.5 * g.steps))
        for g in groups
    ]  # fmt: skip
    out = ds.load_dataset(path)
    n_base = len(base_manifest["tasks"])
    assert out.manifest["tasks"][:n_base] == base_manifest["tasks"]
    assert [t["instruction"] for t in out.manifest["tasks"][n_base:]] == [
        t.instruction for g in groups for t in g.tasks
    ]
    assert out.manifest["num_samples"] == 40 + 3 * 10
    np.testing.assert_array_equal(out.arrays["proprio"][:40], base_arrays["proprio"])
    rec_ids = out.arrays["task_id"][40:]
    assert rec_ids.min() == n_base and rec_ids.max() == n_base + 9  # offset past the base's tasks
    assert out.arrays["episode"][40:].min() > base_arrays["episode"].max()
    dc = out.manifest["data_config"]
    _, _, params = ckpt.load_policy(policy)
    assert dc["corpus"] == "recovery" and dc["takeover"] == [0.1, 0.5]
    assert dc["policy_checksum"] == ckpt.checksum(params) and dc["recovery_samples"] == 30
    assert dc["base"]["data_config"] == base_manifest["data_config"]
    # with a cache dir a rerun (a killed call resumed) reuses the finished groups; another
    # takeover range is another corpus and runs again
    parts = tmp_path / "parts"
    demos.build_recovery(cfg, policy, tmp_path / "c1", (0.1, 0.5), cache_dir=parts)
    calls = len(seen)
    again, _ = demos.build_recovery(cfg, policy, tmp_path / "c2", (0.1, 0.5), cache_dir=parts)
    assert len(seen) == calls and len(list(parts.iterdir())) == len(groups)
    np.testing.assert_array_equal(
        ds.load_dataset(again).arrays["proprio"], ds.load_dataset(tmp_path / "c1").arrays["proprio"]
    )
    demos.build_recovery(cfg, policy, tmp_path / "c3", (0.2, 0.5), cache_dir=parts)
    assert len(seen) == calls + len(groups)


def test_demo_flicker_counts_abandoned_grasps_and_low_reversals():
    spec = importlib.util.spec_from_file_location(
        "demo_flicker", Path(__file__).parents[1] / "tools/demo_flicker.py"
    )
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    # episode 0: close, re-open, close, release (2 re-opens); down, up low, down, up high (1 zrev)
    grip = [-1, 1, -1, 1, 1, -1, -1]
    dz = [-0.5, 0.5, -0.5, 0.5, 0.0, 0.0, 0.0]
    z = [0.10, 0.10, 0.10, 0.30, 0.30, 0.30, 0.30]
    actions = np.zeros((8, 1, 7), np.float32)
    actions[:7, 0, 6], actions[:7, 0, 2] = grip, dz
    actions[7, 0, 6] = 1.0  # episode 1: one step of another task's closing, counted apart
    arrays = {
        "actions": actions,
        "proprio": np.zeros((8, 7), np.float32),
        "episode": np.array([0] * 7 + [1], np.int32),
        "task_id": np.array([0] * 7 + [1], np.int32),
    }
    arrays["proprio"][:7, 2] = z
    f = tool.flicker(arrays, 0)
    assert (f["episodes"], f["steps"], f["reopen"], f["zrev"]) == (1, 7.0, 2.0, 1.0)
    assert tool.flicker(arrays, 1)["reopen"] == 0.0
