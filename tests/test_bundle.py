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
