"""Training, checkpoints, resume, variants and the CLI on the synthetic toy (tiny preset)."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_cf import train as train_cli
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies import dataset as dataset_lib
from mjx_cf.policies import model as model_lib
from mjx_cf.policies import tokenizer, training
from mjx_cf.policies.config import ConfigError

COLOURS = list(dataset_lib.SYNTHETIC_COLOURS)
apply = jax.jit(model_lib.apply_chunk, static_argnums=0)
# the fixture run's config; the resume / CLI / overwrite tests reuse it (one compile) and stop
# early with until_step
VLA = ("train.steps=800", "train.save_interval=400", "train.log_interval=50")
N_TEST = 64  # one test-batch size, so each graphdef's apply compiles once


def _equal_trees(a, b) -> bool:
    leaves = jax.tree.leaves(jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), a, b))
    return jax.tree.structure(a) == jax.tree.structure(b) and all(leaves)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    arrays, manifest = dataset_lib.make_synthetic_dataset(0, 2048)
    return dataset_lib.save_dataset(tmp_path_factory.mktemp("data") / "toy", arrays, manifest)


@pytest.fixture(scope="module")
def dataset(data_dir):
    return dataset_lib.load_dataset(data_dir)


@pytest.fixture(scope="module")
def vla_run(dataset, tmp_path_factory):
    config = training.make_run_config("tiny", "vla", VLA)
    return training.train(config, dataset, tmp_path_factory.mktemp("runs") / "vla", progress=False)


def _counterfactual_set(seed, n=N_TEST):
    """Toy scenes with their instruction A and the chunk/tokens for another present colour B."""
    arrays, _ = dataset_lib.make_synthetic_dataset(seed, n, end_prob=0.0)
    alt_tokens, alt_actions = [], []
    for i in range(n):
        slots = np.flatnonzero(arrays["object_mask"][i])
        rgb = arrays["objects"][i, slots, 8:11]
        palette = np.array(list(dataset_lib.SYNTHETIC_COLOURS.values()))
        colours = np.argmin(np.abs(rgb[:, None] - palette[None]).sum(-1), axis=1)
        j = next(k for k, c in enumerate(colours) if c != arrays["task_id"][i])
        alt_tokens.append(tokenizer.tokenize(f"pick up the {COLOURS[colours[j]]} block"))
        alt_actions.append(
            dataset_lib.expert_chunk(
                arrays["proprio"][i, :3], arrays["objects"][i, slots[j], :3], 8
            )
        )
    obs = {k: jnp.asarray(arrays[k]) for k in ("proprio", "objects", "object_mask")}
    return (
        obs,
        jnp.asarray(arrays["tokens"]),
        arrays["actions"],
        jnp.asarray(np.stack(alt_tokens)),
        np.stack(alt_actions),
    )


def _err(pred, target):
    return np.abs(np.asarray(pred)[..., :3] - target[..., :3]).mean(axis=(-1, -2))


# --------------------------------------------------------------------------- train + language


def test_loss_decreases_and_metrics_logged(vla_run):
    records = [r for r in training.read_metrics(vla_run.run_dir) if "loss" in r]
    assert [r["step"] for r in records] == list(range(50, 801, 50))
    assert all(np.isfinite(r["loss"]) and r["steps_per_s"] > 0 for r in records)
    assert records[-1]["loss"] < 0.5 * records[0]["loss"]
    assert int(vla_run.state.step) == 800
    stored = json.loads((vla_run.run_dir / ckpt.CONFIG_FILE).read_text())
    assert stored["run"]["model"]["use_language"] is True and stored["data"]["num_samples"] == 2048


def test_trained_vla_follows_the_instruction(vla_run):
    obs, tokens_a, expert_a, tokens_b, expert_b = _counterfactual_set(1)
    rng = jax.random.key(0)
    pred_a = apply(vla_run.graphdef, vla_run.params, obs, tokens_a, rng)
    pred_b = apply(vla_run.graphdef, vla_run.params, obs, tokens_b, rng)
    # the same scene, two instructions: each chunk heads to its own object
    assert np.mean(_err(pred_a, expert_a) < _err(pred_a, expert_b)) > 0.85
    assert np.mean(_err(pred_b, expert_b) < _err(pred_b, expert_a)) > 0.85
    assert _err(pred_a, expert_a).mean() < 0.5 * _err(expert_b, expert_a).mean()


# -------------------------------------------------------------------------------- checkpoints


def test_save_restore_gives_identical_params_and_outputs(vla_run):
    config, graphdef, params = ckpt.load_policy(vla_run.run_dir)
    assert config == vla_run.config.model
    assert _equal_trees(params, vla_run.params)
    obs, tokens, *_ = _counterfactual_set(2)
    rng = jax.random.key(1)
    np.testing.assert_array_equal(
        np.asarray(apply(graphdef, params, obs, tokens, rng)),
        np.asarray(apply(vla_run.graphdef, vla_run.params, obs, tokens, rng)),
    )
    _, _, raw = ckpt.load_policy(vla_run.run_dir, use_ema=False)
    assert _equal_trees(raw, model_lib.to_state(config, vla_run.state.params))
    assert not _equal_trees(raw, params)  # EMA differs from the raw weights
    _, _, early = ckpt.load_policy(vla_run.run_dir / ckpt.CHECKPOINT_DIR / "400")
    assert not _equal_trees(early, params)
    with pytest.raises(ckpt.CheckpointError, match="step 7 not found"):
        ckpt.load_policy(vla_run.run_dir, step=7)


def test_export_policy_round_trip(vla_run, tmp_path):
    out = ckpt.export_policy(vla_run.run_dir, tmp_path / "exported")
    _, _, params = ckpt.load_policy(out)
    assert _equal_trees(params, vla_run.params)
    assert not (out / ckpt.CHECKPOINT_DIR / "800" / "train").exists()
    # its readable copy is the metadata it stores (with this export's checksums, not the run's)
    assert json.loads((out / ckpt.CONFIG_FILE).read_text()) == ckpt.read_metadata(out)[2]
    with pytest.raises(ckpt.CheckpointError, match="EMA"):
        ckpt.load_policy(out, use_ema=False)


def _size(path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _rounded_to_float16(params):
    return jax.tree.map(lambda x: x.astype(jnp.float16).astype(jnp.float32), params)


def test_a_float16_export_stores_half_and_loads_the_rounded_weights_as_float32(vla_run, tmp_path):
    full = ckpt.export_policy(vla_run.run_dir, tmp_path / "fp32")
    half = ckpt.export_policy(vla_run.run_dir, tmp_path / "fp16", dtype="float16")
    _, _, params = ckpt.load_policy(half)
    assert _equal_trees(params, _rounded_to_float16(vla_run.params))
    assert not _equal_trees(params, vla_run.params)
    assert {str(x.dtype) for x in jax.tree.leaves(params)} == {"float32"}
    assert _size(half) < 0.6 * _size(full)
    with pytest.raises(ckpt.CheckpointError, match="dtype 'float8'.*float16"):
        ckpt.export_policy(vla_run.run_dir, tmp_path / "fp8", dtype="float8")
    assert not (tmp_path / "fp8").exists()
    # the stored dtype is checked like every shape: arrays that are not what the metadata says fail
    meta_file = next(half.glob("checkpoints/*/metadata/metadata"))
    meta = json.loads(meta_file.read_text())
    del meta["stored_dtype"]
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="expected .* float32, found .* float16"):
        ckpt.load_policy(half)


def test_the_bundle_installs_its_policies_in_the_export_dtype(vla_run, tmp_path):
    from mjx_cf import bundle

    full = ckpt.export_policy(vla_run.run_dir, tmp_path / "fp32")
    bundle.install(bundle.PRESETS["tiny"], {"pre_l1": full, "vla_l1": full}, dest=tmp_path / "pkg")
    assert sorted(p.name for p in (tmp_path / "pkg").iterdir()) == ["BUNDLE.json", "vla_l1"]
    _, _, params = ckpt.load_policy(tmp_path / "pkg" / "vla_l1")
    assert _equal_trees(params, _rounded_to_float16(vla_run.params))  # the default: float16
    (meta,) = bundle.read_record(tmp_path / "pkg").values()  # the one head installed
    assert meta["export_dtype"] == "float16"
    recipe = bundle.config_record(bundle.PRESETS["tiny"])
    assert meta["bundle_config"] == {k: v for k, v in recipe.items() if k != "heads"}


def test_the_bundle_record_keeps_each_installed_heads_recipe(vla_run, tmp_path):
    """A head installed by another call (another machine or recipe) keeps its own record while
    its policies are installed; reinstalling a head replaces its record, a removed head's goes."""
    from mjx_cf import bundle

    full = ckpt.export_policy(vla_run.run_dir, tmp_path / "fp32")
    pkg = tmp_path / "pkg"
    l1 = dataclasses.replace(bundle.PRESETS["tiny"], heads=("l1",))
    flow = dataclasses.replace(l1, heads=("flow",), finetune_steps=41)
    bundle.install(l1, {"vla_l1": full}, dest=pkg)
    bundle.install(flow, {"vla_flow": full, "va_flow": full}, dest=pkg, dtype="float32")
    record = bundle.read_record(pkg)
    assert sorted(record) == ["flow", "l1"]
    assert record["l1"]["bundle_config"]["finetune_steps"] == l1.finetune_steps
    assert record["l1"]["export_dtype"] == "float16"
    assert record["flow"]["bundle_config"]["finetune_steps"] == 41
    assert record["flow"]["export_dtype"] == "float32"
    bundle.install(flow, {"vla_l1": full}, dest=pkg)  # l1 policies from the flow recipe's call
    assert bundle.read_record(pkg)["l1"]["bundle_config"]["finetune_steps"] == 41
    shutil.rmtree(pkg / "vla_l1")
    bundle.install(flow, {"vla_flow": full}, dest=pkg)
    assert sorted(bundle.read_record(pkg)) == ["flow"]
    # a one-recipe record (installs before 2026-12-22) reads as that recipe for each of its heads
    old = {"bundle_config": {**bundle.config_record(l1), "heads": ["l1", "flow"]}, "device": "cpu"}
    (pkg / "BUNDLE.json").write_text(json.dumps(old))
    record = bundle.read_record(pkg)
    assert sorted(record) == ["flow", "l1"]
    assert record["flow"] == record["l1"]
    assert "heads" not in record["l1"]["bundle_config"]
    assert bundle.read_record(tmp_path / "nothing") == {}


@pytest.mark.filterwarnings(
    "ignore::pytest.PytestUnraisableExceptionWarning"
)  # orbax, after a read error
def test_corrupt_or_mismatched_checkpoints_raise(vla_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(vla_run.run_dir, run)
    step_dir = run / ckpt.CHECKPOINT_DIR / "800"
    with pytest.raises(ckpt.CheckpointError, match="does not exist"):
        ckpt.load_policy(tmp_path / "nope")
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint steps"):
        ckpt.load_policy(tmp_path)

    meta_file = step_dir / "metadata" / "metadata"
    meta = json.loads(meta_file.read_text())
    meta["run"]["model"]["d_model"] = 48
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="does not match its config.*expected.*found"):
        ckpt.load_policy(run)
    meta["run"]["model"]["d_model"] = 32
    meta["run"]["model"]["n_layers"] = 1
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="n_layers"):
        ckpt.load_policy(run)
    meta_file.write_text("{not json")
    with pytest.raises(ckpt.CheckpointError, match="metadata"):
        ckpt.load_policy(run)

    step_dir = run / ckpt.CHECKPOINT_DIR / "400"
    # well-formed array data that is not what was saved (step 800's weights under step 400's
    # metadata): orbax reads it without complaint; only the recorded checksum catches it
    shutil.rmtree(step_dir / "policy")
    shutil.copytree(run / ckpt.CHECKPOINT_DIR / "800" / "policy", step_dir / "policy")
    with pytest.raises(ckpt.CheckpointError, match="corrupt: checksum"):
        ckpt.load_policy(run, step=400)
    files = [f for f in (step_dir / "policy").rglob("*") if f.is_file()]
    biggest = max(files, key=lambda f: f.stat().st_size)  # the array data
    blob = bytearray(biggest.read_bytes())
    mid = len(blob) // 2
    blob[mid : mid + 16] = bytes(b ^ 0xFF for b in blob[mid : mid + 16])  # flipped bits
    biggest.write_bytes(bytes(blob))
    # caught by the checksum, or earlier by the compressed store's own framing
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        ckpt.load_policy(run, step=400)
    biggest.write_bytes(bytes(blob[:1000]))  # truncated: caught by orbax / tensorstore
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        ckpt.load_policy(run, step=400)
    shutil.rmtree(step_dir / "policy")
    with pytest.raises(ckpt.CheckpointError, match="missing"):
        ckpt.load_policy(run, step=400)


# ----------------------------------------------------------------------------- resume + CLI


def test_resume_is_bit_identical_and_cli(data_dir, dataset, tmp_path):
    # uninterrupted to step 30, through the CLI
    argv = ["--data", str(data_dir), "--preset", "tiny", "--no-progress", "--set", *VLA]
    assert train_cli.main([*argv, "--out", str(tmp_path / "a"), "--until-step", "30"]) == 0
    _, _, ema_a = ckpt.load_policy(tmp_path / "a")
    _, _, raw_a = ckpt.load_policy(tmp_path / "a", use_ema=False)
    # interrupted at step 10 (checkpointed), then resumed to step 30, through the library
    config = training.make_run_config("tiny", "vla", VLA)
    part = training.train(config, dataset, tmp_path / "b", until_step=10, progress=False)
    assert int(part.state.step) == 10
    with open(tmp_path / "b" / ckpt.METRICS_FILE, "a") as f:  # a record the crash left behind
        f.write(json.dumps({"step": 20, "loss": -1.0}) + "\n")
    resumed = training.train(
        None, dataset, tmp_path / "b", resume=True, until_step=30, progress=False
    )
    assert int(resumed.state.step) == 30
    assert _equal_trees(resumed.params, ema_a)
    assert _equal_trees(model_lib.to_state(config.model, resumed.state.params), raw_a)
    assert [r["step"] for r in training.read_metrics(tmp_path / "b")] == [10, 30]
    loss_at_30 = lambda run: training.read_metrics(run)[-1]["loss"]  # noqa: E731
    assert loss_at_30(tmp_path / "a") == loss_at_30(tmp_path / "b")

    # resume refuses a changed config or dataset
    other = training.make_run_config("tiny", "vla", (*VLA, "train.lr=0.1"))
    with pytest.raises(ckpt.CheckpointError, match="train.lr"):
        training.train(other, dataset, tmp_path / "b", resume=True, progress=False)
    arrays, manifest = dataset_lib.make_synthetic_dataset(5, 64)
    with pytest.raises(ckpt.CheckpointError, match="dataset differs"):
        training.train(None, dataset_lib.Dataset(arrays, manifest), tmp_path / "b", resume=True)
    with pytest.raises(ckpt.CheckpointError, match="nothing to resume"):
        training.train(None, dataset, tmp_path / "empty", resume=True)
    resume_argv = ["--data", str(data_dir), "--out", str(tmp_path / "b"), "--resume"]
    assert train_cli.main([*resume_argv, "--set", "train.lr=0.1"]) == 2
    assert (
        train_cli.main(["--data", str(data_dir), "--out", str(tmp_path / "a"), "--preset", "tiny"])
        == 2
    )


def test_overwrite_refusal(dataset, tmp_path):
    config = training.make_run_config("tiny", "vla", VLA)
    training.train(config, dataset, tmp_path / "run", until_step=1, progress=False)
    with pytest.raises(ckpt.CheckpointError, match="--overwrite"):
        training.train(config, dataset, tmp_path / "run", until_step=1, progress=False)
    again = training.train(
        config, dataset, tmp_path / "run", until_step=2, overwrite=True, progress=False
    )
    assert ckpt.resolve(tmp_path / "run")[1] == 2 and int(again.state.step) == 2
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "notes.txt").write_text("keep me")
    with pytest.raises(ckpt.CheckpointError, match="refusing to delete"):
        training.train(config, dataset, tmp_path / "precious", overwrite=True, progress=False)
    assert (tmp_path / "precious" / "notes.txt").read_text() == "keep me"


# ---------------------------------------------------------------------------------- variants


def test_flow_head_with_language_dropout(dataset, tmp_path):
    variant, head = "vla_dropout", "flow"
    calls = []

    def eval_fn(graphdef, params):
        calls.append(int(jnp.asarray(jax.tree.leaves(params)[0]).size))
        return {"score": 1.0}

    overrides = [
        "train.steps=60",
        "train.log_interval=10",
        "train.eval_interval=30",
        f"model.head={head}",
    ]
    config = training.make_run_config("tiny", variant, overrides)
    result = training.train(config, dataset, tmp_path / variant, eval_fn=eval_fn, progress=False)
    records = training.read_metrics(tmp_path / variant)
    losses = [r["loss"] for r in records if "loss" in r]
    assert losses[-1] < losses[0]
    assert [r["step"] for r in records if "eval/score" in r] == [30, 60] and len(calls) == 2
    assert result.config.model.use_language is True
    obs, tokens_a, _, tokens_b, _ = _counterfactual_set(3)
    rng = jax.random.key(2)
    a = np.asarray(apply(result.graphdef, result.params, obs, tokens_a, rng))
    b = np.asarray(apply(result.graphdef, result.params, obs, tokens_b, rng))
    assert np.all(np.isfinite(a)) and a.shape == (N_TEST, 8, 7)
    assert not np.array_equal(a, b)
    assert np.all(np.abs(a) <= 1.0)


def _one_instruction_per_task(seed, n):
    """A toy corpus whose tokens are each task's manifest instruction (as demo corpora are),
    with a few null-instruction samples."""
    arrays, manifest = dataset_lib.make_synthetic_dataset(seed, n)
    texts = [t["instruction"] for t in manifest["tasks"]]
    arrays["tokens"] = tokenizer.tokenize_batch(texts)[arrays["task_id"]]
    arrays["tokens"][:5] = 0
    return dataset_lib.Dataset(arrays, manifest)


def test_a_corpus_is_reencoded_at_the_models_token_length(tmp_path):
    ds = _one_instruction_per_task(3, 256)
    wide = dataset_lib.tokens_at(ds, 40)
    assert wide.shape == (256, 40) and np.array_equal(wide[:, :24], ds.arrays["tokens"])
    assert not wide[:5].any()  # null instructions stay null
    mixed, _ = dataset_lib.make_synthetic_dataset(3, 256)  # several phrasings per task
    with pytest.raises(dataset_lib.DatasetError, match="train with model.max_tokens=24"):
        dataset_lib.tokens_at(dataset_lib.Dataset(mixed, ds.manifest), 40)
    config = training.make_run_config(
        "tiny", "vla", ("train.steps=3", "train.save_interval=3", "model.max_tokens=40")
    )
    run = training.train(config, ds, tmp_path / "wide", progress=False)
    cfg, graphdef, params = ckpt.load_policy(run.run_dir)
    assert cfg.max_tokens == 40
    obs = {k: jnp.asarray(ds.arrays[k][:4]) for k in ("proprio", "objects", "object_mask")}
    chunk = model_lib.apply_chunk(graphdef, params, obs, jnp.asarray(wide[:4]), jax.random.key(0))
    assert chunk.shape == (4, cfg.horizon, 7) and bool(jnp.all(jnp.isfinite(chunk)))


def test_language_dropout_rate():
    tokens = jnp.ones((4000, 24), jnp.int32)
    dropped = training.drop_language(tokens, jax.random.key(0), 0.25)
    rows_null = np.asarray(jnp.all(dropped == 0, axis=1))
    assert abs(rows_null.mean() - 0.25) < 0.03
    assert np.all(np.asarray(dropped)[~rows_null] == 1)


def test_va_lora_from_vla(vla_run, dataset, tmp_path):
    with pytest.raises(ConfigError, match="--init"):
        training.train(training.make_run_config("tiny", "va_lora"), dataset, tmp_path / "x")
    rank0 = training.make_run_config("tiny", "va_lora", init=vla_run.run_dir)
    with pytest.raises(ConfigError, match="lora_rank"):
        training.train(rank0, dataset, tmp_path / "x", init=vla_run.run_dir)
    overrides = [
        "model.lora_rank=4",
        "train.steps=40",
        "train.log_interval=10",
        "train.save_interval=20",
    ]
    config = training.make_run_config("tiny", "va_lora", overrides, init=vla_run.run_dir)
    full = training.train(config, dataset, tmp_path / "lora", init=vla_run.run_dir, progress=False)
    _check_adapter_exports(vla_run, full, tmp_path)
    # the merged VA has exactly the VLA's tree and differs from it
    cfg, graphdef, params = ckpt.load_policy(tmp_path / "lora")
    assert cfg.use_language is False and cfg.lora_rank == 4
    assert jax.tree.structure(params) == jax.tree.structure(vla_run.params)
    assert all(
        jax.tree.leaves(jax.tree.map(lambda a, b: a.shape == b.shape, params, vla_run.params))
    )
    assert _equal_trees(params, full.params) and not _equal_trees(params, vla_run.params)
    # embeddings are not adapted
    np.testing.assert_array_equal(
        np.asarray(params["word_embed"]["embedding"][...]),
        np.asarray(vla_run.params["word_embed"]["embedding"][...]),
    )
    obs, tokens_a, _, tokens_b, _ = _counterfactual_set(4)
    rng = jax.random.key(0)
    a = apply(graphdef, params, obs, tokens_a, rng)
    np.testing.assert_array_equal(
        np.asarray(a), np.asarray(apply(graphdef, params, obs, tokens_b, rng))
    )
    # the VA runs under the VLA's graphdef with null tokens (how guidance stacks them)
    null = jnp.zeros_like(tokens_a)
    np.testing.assert_array_equal(
        np.asarray(a), np.asarray(apply(vla_run.graphdef, params, obs, null, rng))
    )
    # its export zeroes the word / stem rows a VA never reads: same outputs, fewer stored bytes
    exported = ckpt.export_policy(tmp_path / "lora", tmp_path / "lora_export")
    _, _, pruned = ckpt.load_policy(exported)
    for name in model_lib.LANGUAGE_TABLES:
        table, kept = (np.asarray(p[name]["embedding"][...]) for p in (pruned, params))
        assert not table[1:].any() and kept[1:].any()
        np.testing.assert_array_equal(table[0], kept[0])
    rest = {k: v for k, v in pruned.items() if k not in model_lib.LANGUAGE_TABLES}
    assert _equal_trees(rest, {k: params[k] for k in rest})
    np.testing.assert_array_equal(
        np.asarray(a), np.asarray(apply(graphdef, pruned, obs, tokens_b, rng))
    )
    np.testing.assert_array_equal(
        np.asarray(a), np.asarray(apply(vla_run.graphdef, pruned, obs, null, rng))
    )
    meta = json.loads((exported / ckpt.CONFIG_FILE).read_text())
    assert meta["zeroed_unread"] == ["word_embed/embedding[1:]", "stem_embed/embedding[1:]"]
    vla_export = ckpt.export_policy(vla_run.run_dir, tmp_path / "vla_export")
    assert "zeroed_unread" not in json.loads((vla_export / ckpt.CONFIG_FILE).read_text())
    assert _size(exported) < _size(vla_export)
    # LoRA runs resume bit-identically too (adapters, their EMA and the base are checkpointed)
    training.train(
        config, dataset, tmp_path / "lora2", init=vla_run.run_dir, until_step=20, progress=False
    )
    resumed = training.train(None, dataset, tmp_path / "lora2", resume=True, progress=False)
    assert _equal_trees(resumed.params, full.params)


def _check_adapter_exports(vla_run, lora, tmp_path):
    """R4 stored as adapters over an exported VLA loads as that VLA's weights + the adapters."""
    from mjx_cf import bundle
    from mjx_cf.policies import lora as lora_lib

    base16 = ckpt.export_policy(vla_run.run_dir, tmp_path / "pkg" / "vla", dtype="float16")
    out = ckpt.export_policy(lora.run_dir, tmp_path / "pkg" / "va", lora_base=base16)
    _, _, params = ckpt.load_policy(out)
    base_weights = _rounded_to_float16(model_lib.to_pure_dict(vla_run.params))
    expected = lora_lib.merge_lora(base_weights, lora.state.ema_params)
    assert _equal_trees(model_lib.to_pure_dict(params), expected)
    merged16 = ckpt.export_policy(lora.run_dir, tmp_path / "merged16", dtype="float16")
    assert _size(out) < 0.7 * _size(merged16)  # the tiny model: mostly metadata either way
    assert ckpt.read_metadata(out)[2]["lora_base"]["path"] == "../vla"
    # the sweep loads it as a prior and names the VLA it stands on among the weights it ran
    from mjx_cf.evaluate import sweep as sweep_lib

    cond, prior = sweep_lib.policies_for("l1", "va_lora", str(base16), str(out))
    assert _equal_trees(model_lib.to_pure_dict(prior.params), expected)
    assert prior.identity["lora_base"]["checksum"] == cond.identity["checksum"]
    # moved without its base, or over a base that changed since: one message, naming the base
    shutil.copytree(out, tmp_path / "alone")
    with pytest.raises(ckpt.CheckpointError, match="its base .* is not there"):
        ckpt.load_policy(tmp_path / "alone")
    # adapters over weights they were not trained on are refused before anything is written
    with pytest.raises(ckpt.CheckpointError, match="trained on other weights"):
        ckpt.export_policy(lora.run_dir, tmp_path / "wrong", lora_base=merged16)
    assert not (tmp_path / "wrong").exists()
    with pytest.raises(ckpt.CheckpointError, match="not a LoRA run"):
        ckpt.export_policy(vla_run.run_dir, tmp_path / "wrong", lora_base=base16)

    # the bundle: R4 as adapters over the installed VLA (the default) or merged
    base32 = ckpt.export_policy(vla_run.run_dir, tmp_path / "export" / "vla_l1")
    ad32 = ckpt.export_policy(lora.run_dir, tmp_path / "export" / "va_lora_l1", lora_base=base32)
    exported = {"vla_l1": base32, "va_lora_l1": ad32}
    tiny = bundle.PRESETS["tiny"]
    with pytest.raises(ConfigError, match="not installed with them"):
        bundle.install(tiny, {"va_lora_l1": ad32}, dest=tmp_path / "nopkg")
    assert not (tmp_path / "nopkg").exists()
    for storage in bundle.LORA_STORAGE:
        pkg = tmp_path / f"bundle_{storage}"
        bundle.install(tiny, exported, dest=pkg, lora_storage=storage)
        _, _, installed = ckpt.load_policy(pkg / "va_lora_l1")
        meta = ckpt.read_metadata(pkg / "va_lora_l1")[2]
        if storage == "adapters":
            assert _equal_trees(model_lib.to_pure_dict(installed), expected)
            assert meta["lora_base"]["path"] == "../vla_l1"
        else:  # the merged float32 weights, rounded: how R4 was stored before
            rounded = _rounded_to_float16(model_lib.to_pure_dict(lora.params))
            merged, _ = model_lib.zero_unread(lora.config.model, rounded)
            assert _equal_trees(model_lib.to_pure_dict(installed), merged)
            assert "lora_base" not in meta
        assert bundle.read_record(pkg)["l1"]["lora_storage"] == storage
    # replacing the base after the adapters were installed over it is caught at load
    ckpt.export_policy(vla_run.run_dir, tmp_path / "bundle_adapters" / "vla_l1", overwrite=True)
    with pytest.raises(ckpt.CheckpointError, match="has checksum .* exported over"):
        ckpt.load_policy(tmp_path / "bundle_adapters" / "va_lora_l1")
