"""The checkpoint recipe's work-dir guard (the recipe itself trains: `python -m mjx_cf.bundle`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mjx_cf import bundle
from mjx_cf.policies.config import ConfigError
from mjx_cf.scenes.randomize import RandomConfig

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


def test_the_bundled_recipe_still_reads_as_its_preset():
    """Fields added since the bundle was made stay out of the record at their defaults, so the
    shipped checkpoints' recipe (and every older work dir and knob-study run) still matches."""
    shipped = bundle.read_record(Path(bundle.CHECKPOINT_DIR))
    # both families: the GPU recipe (H100, 2026-12-22; README, "Bundled checkpoints")
    made_by = {"l1": "default", "flow": "default"}
    assert sorted(shipped) == sorted(made_by)
    for head, preset in made_by.items():
        record = bundle.config_record(bundle.PRESETS[preset])
        record.pop("heads")
        assert shipped[head]["bundle_config"] == record, head
    record = bundle.config_record(bundle.PRESETS["cpu_all_default"])
    assert "p_articulated" not in record["data"]["randomize"]
    on = dataclasses.replace(
        TINY, data=dataclasses.replace(TINY.data, randomize=RandomConfig(p_articulated=0.5))
    )
    assert bundle.config_record(on)["data"]["randomize"]["p_articulated"] == 0.5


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


def test_finetune_language_dropout_trains_the_vla_with_null_instructions(tmp_path, monkeypatch):
    assert "finetune_language_dropout" not in bundle.config_record(TINY)  # older work dirs match
    drop = dataclasses.replace(TINY, finetune_language_dropout=0.2)
    assert bundle.config_record(drop)["finetune_language_dropout"] == 0.2
    with pytest.raises(ConfigError, match="finetune_language_dropout .* must be in"):
        dataclasses.replace(TINY, finetune_language_dropout=1.0)

    seen = []
    monkeypatch.setattr(
        bundle.training,
        "make_run_config",
        lambda preset, variant, ov, init: seen.append((variant, [o for o in ov if "dropout" in o])),
    )
    monkeypatch.setattr(
        bundle.training, "train", lambda rc, data, out, **k: out.mkdir(parents=True)
    )
    bundle._train_vla(tmp_path, "plain", tmp_path, TINY, None, "l1")
    bundle._train_vla(tmp_path, "drop", tmp_path, drop, None, "l1")
    bundle._train_pre(tmp_path, "pre", tmp_path, drop, "l1")  # pretraining keeps its own share
    assert seen == [
        ("vla", []),
        ("vla_dropout", ["train.language_dropout=0.2"]),
        ("vla", []),
    ]


def test_every_stage_gets_its_null_share(tmp_path, monkeypatch):
    cfg = dataclasses.replace(
        TINY, heads=("l1",), finetune_language_dropout=0.1, r2_language_dropout=0.4
    )
    assert bundle.config_record(cfg)["r2_language_dropout"] == 0.4
    assert "r2_language_dropout" not in bundle.config_record(TINY)  # 0.15: older work dirs match
    with pytest.raises(ConfigError, match="r2_language_dropout .* must be in"):
        dataclasses.replace(TINY, r2_language_dropout=0.0)

    def corpus(data, which, out, **k):
        out.mkdir(parents=True)
        return None, {"num_samples": 1, "episodes_kept": 1, "episodes_run": 1}

    seen = {}
    monkeypatch.setattr(bundle.demos, "build_corpus", corpus)
    monkeypatch.setattr(
        bundle.training,
        "make_run_config",
        lambda preset, variant, ov, init: (variant, [o for o in ov if "dropout" in o]),
    )

    def train(rc, data, out, **k):
        seen[out.name] = rc
        out.mkdir(parents=True)

    monkeypatch.setattr(bundle.training, "train", train)
    monkeypatch.setattr(bundle.ckpt, "export_policy", lambda src, dst, **k: dst.mkdir(parents=True))
    bundle.run(cfg, tmp_path)
    assert seen == {
        "pre_l1": ("vla", []),
        "vla_l1": ("vla_dropout", ["train.language_dropout=0.1"]),
        "va_l1": ("va", []),
        "vla_dropout_l1": ("vla_dropout", ["train.language_dropout=0.4"]),
        "va_lora_l1": ("va_lora", []),
    }


def test_a_dagger_round_retrains_every_finetuning_stage_on_the_recovery_corpus(
    tmp_path, monkeypatch
):
    assert "recovery_demos" not in bundle.config_record(TINY)  # older work dirs match
    assert "recovery_takeover" not in bundle.config_record(TINY)
    cfg = dataclasses.replace(TINY, heads=("l1",), recovery_demos=3, recovery_takeover=(0.2, 0.5))
    assert bundle.config_record(cfg)["recovery_takeover"] == [0.2, 0.5]
    for bad in ({"recovery_demos": -1}, {"recovery_takeover": (0.6, 0.2)}):
        with pytest.raises(ConfigError, match="recovery_"):
            dataclasses.replace(TINY, **bad)

    def corpus(data, which, out, **k):
        out.mkdir(parents=True)
        return None, {"num_samples": 1, "episodes_kept": 1, "episodes_run": 1}

    recovered = []

    def recovery(data, policy, out, takeover, base, **k):
        recovered.append((data.lin_demos, Path(policy).name, out.name, takeover, base.name))
        out.mkdir(parents=True)
        (out / "manifest.json").write_text("{}")
        return out, {"recovery_samples": 7, "episodes_kept": 2, "episodes_run": 3}

    seen = {}
    monkeypatch.setattr(bundle.demos, "build_corpus", corpus)
    monkeypatch.setattr(bundle.demos, "build_recovery", recovery)
    monkeypatch.setattr(bundle.training, "make_run_config", lambda *a: None)

    def train(rc, data, out, init=None, **k):
        seen[out.name] = (Path(data).name, init and Path(init).name)
        out.mkdir(parents=True)

    monkeypatch.setattr(bundle.training, "train", train)
    exported = {}
    monkeypatch.setattr(
        bundle.ckpt,
        "export_policy",
        lambda src, dst, **k: (exported.__setitem__(dst.name, src.name), dst.mkdir(parents=True)),
    )
    bundle.run(cfg, tmp_path)
    # the round-0 VLA drives the recovery episodes (recovery_demos per task, appended to the demos)
    assert recovered == [(3, "vla_l1", "recovery_l1", (0.2, 0.5), "finetune")]
    assert seen == {
        "pre_l1": ("pretrain", None),
        "vla_l1": ("finetune", "pre_l1"),
        "vla_r1_l1": ("recovery_l1", "pre_l1"),
        "va_l1": ("recovery_l1", "pre_l1"),
        "vla_dropout_l1": ("recovery_l1", "pre_l1"),
        "va_lora_l1": ("recovery_l1", "vla_r1_l1"),
    }
    assert exported["vla_l1"] == "vla_r1_l1"  # what ships is the round-1 VLA
    monkeypatch.setattr(bundle, "_is_adapter_export", lambda path: True)
    bundle.run(cfg, tmp_path)  # finished: nothing is generated or trained again
    assert len(recovered) == 1 and len(seen) == 6


def test_r4_exports_are_adapters_and_old_merged_ones_are_exported_again(tmp_path, monkeypatch):
    cfg = dataclasses.replace(TINY, heads=("l1",))

    def corpus(data, which, out, **k):
        out.mkdir(parents=True)
        return None, {"num_samples": 1, "episodes_kept": 1, "episodes_run": 1}

    monkeypatch.setattr(bundle.demos, "build_corpus", corpus)
    monkeypatch.setattr(bundle.training, "make_run_config", lambda *a, **k: None)
    monkeypatch.setattr(
        bundle.training, "train", lambda rc, data, out, **k: out.mkdir(parents=True)
    )
    calls = []

    def export(src, dst, **k):
        calls.append((dst.name, k.get("lora_base")))
        dst.mkdir(parents=True, exist_ok=True)

    monkeypatch.setattr(bundle.ckpt, "export_policy", export)
    bundle.run(cfg, tmp_path)
    base = tmp_path / "export" / "vla_l1"
    assert dict(calls) == {
        "pre_l1": None, "vla_l1": None, "va_l1": None, "vla_dropout_l1": None, "va_lora_l1": base
    }  # fmt: skip
    # a work dir whose R4 export holds merged weights (made before adapters): only R4 is redone
    calls.clear()
    monkeypatch.setattr(bundle, "_is_adapter_export", lambda path: False)
    bundle.run(cfg, tmp_path)
    assert calls == [("va_lora_l1", base)]
    calls.clear()
    monkeypatch.setattr(bundle, "_is_adapter_export", lambda path: True)
    bundle.run(cfg, tmp_path)
    assert calls == []


def test_model_size_sets_the_first_stage_and_is_recorded_only_when_set(tmp_path, monkeypatch):
    assert "d_model" not in bundle.config_record(TINY)  # older work dirs still match
    wide = dataclasses.replace(TINY, d_model=48, num_layers=3)
    record = bundle.config_record(wide)
    assert (record["d_model"], record["num_layers"]) == (48, 3)
    with pytest.raises(ConfigError, match="num_layers must be an integer >= 0"):
        dataclasses.replace(TINY, num_layers=-1)
    with pytest.raises(ConfigError, match="not divisible by model.num_heads"):
        dataclasses.replace(TINY, d_model=33)  # the tiny preset's 2 heads

    real = bundle.training.make_run_config
    bases = {}  # the model of each checkpoint a stage may start from
    seen = []

    def make(preset, variant, ov, init):
        seen.append((init, ov))
        rc = real(preset, variant, ov)
        return rc if init is None else dataclasses.replace(rc, model=bases[init])

    def train(rc, data, out, **k):
        seen.append(rc)
        out.mkdir(parents=True)

    monkeypatch.setattr(bundle.training, "make_run_config", make)
    monkeypatch.setattr(bundle.training, "train", train)
    bundle._train_pre(tmp_path, "pre", tmp_path, wide, "l1")
    model = seen[-1].model
    assert (model.d_model, model.num_layers) == (48, 3)
    assert model.num_heads == TINY.model_config().num_heads
    # a stage started from a checkpoint takes that checkpoint's model, which must be the size the
    # recipe asks for: a base of another size is refused before anything trains
    bases = {tmp_path / "pre": model, tmp_path / "tiny_base": TINY.model_config()}
    bundle._train_vla(tmp_path, "vla", tmp_path, wide, tmp_path / "pre", "l1")
    init, ov = seen[-2]
    assert init == tmp_path / "pre" and not any(o.startswith("model.") for o in ov)
    assert seen[-1].model == model
    with pytest.raises(
        ConfigError,
        match="a d_model=32 num_layers=1 max_tokens=24 model, but the recipe asks for d_model=48",
    ):
        bundle._train_vla(tmp_path, "vla2", tmp_path, wide, tmp_path / "tiny_base", "l1")
    assert not (tmp_path / "runs" / "vla2").exists()


def test_a_bad_export_dtype_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ConfigError, match="export dtype must be one of .*'int8'"):
        bundle.install(TINY, {"vla_l1": tmp_path / "nowhere"}, dest=tmp_path / "pkg", dtype="int8")
    assert not (tmp_path / "pkg").exists()
    # the recipe checks its install options before any work, not hours later
    with pytest.raises(ConfigError, match="lora storage must be one of .*'adapters'.*'zip'"):
        bundle.run(TINY, tmp_path / "work", export=True, lora_storage="zip")
    with pytest.raises(ConfigError, match="export dtype must be one of"):
        bundle.run(TINY, tmp_path / "work", export=True, export_dtype="int8")
    assert not (tmp_path / "work").exists()
