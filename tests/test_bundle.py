"""The checkpoint recipe's work-dir guard (the recipe itself trains: `python -m mjx_cf.bundle`)."""

from __future__ import annotations

import dataclasses

import pytest

from mjx_cf import bundle
from mjx_cf.policies.config import ConfigError

TINY = bundle.PRESETS["tiny"]


def test_a_work_dir_keeps_its_recipe(tmp_path):
    bundle.check_work_dir(TINY, tmp_path)
    assert (tmp_path / bundle.WORK_CONFIG).exists()
    bundle.check_work_dir(TINY, tmp_path)  # same recipe: continue
    bundle.check_work_dir(dataclasses.replace(TINY, heads=("l1",)), tmp_path)  # one head's worker
    other = dataclasses.replace(TINY, finetune_steps=TINY.finetune_steps + 1)
    with pytest.raises(ConfigError, match="finetune_steps") as e:
        bundle.check_work_dir(other, tmp_path)
    assert "new --work" in str(e.value)


def test_the_cli_refuses_another_recipe_before_any_work(tmp_path, capsys):
    bundle.check_work_dir(TINY, tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = bundle.main(
        ["--work", str(tmp_path), "--preset", "tiny", "--set", "pretrain_language_dropout=0.2"]
    )
    assert rc == 2
    assert "pretrain_language_dropout" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing generated or trained


def test_train_seed_makes_a_replicate_run_and_is_recorded_only_when_set(tmp_path, monkeypatch):
    assert "train_seed" not in bundle.config_record(TINY)  # older work dirs still match
    rep = dataclasses.replace(TINY, train_seed=3)
    assert bundle.config_record(rep)["train_seed"] == 3
    bundle.check_work_dir(TINY, tmp_path)
    with pytest.raises(ConfigError, match="train_seed"):
        bundle.check_work_dir(rep, tmp_path)
    with pytest.raises(ConfigError, match="train_seed must be an integer >= 0"):
        dataclasses.replace(TINY, train_seed=-1)

    seen = []  # every training stage gets the seed (the demos keep data.seed)
    monkeypatch.setattr(
        bundle.training, "make_run_config", lambda preset, variant, ov, init: seen.append(ov)
    )
    monkeypatch.setattr(
        bundle.training, "train", lambda rc, data, out, **k: out.mkdir(parents=True)
    )
    bundle._train(tmp_path, "vla", tmp_path, rep, "vla", 5, None, "l1")
    bundle._train_pre(tmp_path, "pre", tmp_path, rep, "l1")
    assert all("train.seed=3" in ov for ov in seen) and len(seen) == 2
