"""Tokenizer, configs, models, LoRA and the dataset format (no training)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mjx_cf.policies import config as config_lib
from mjx_cf.policies import dataset as dataset_lib
from mjx_cf.policies import lora as lora_lib
from mjx_cf.policies import model as model_lib
from mjx_cf.policies import tokenizer

TINY = config_lib.MODEL_PRESETS["tiny"]
B = 4


# ------------------------------------------------------------------------------- tokenizer


def test_tokenizer_shapes_determinism_and_null():
    t = tokenizer.tokenize("Pick up the alphabet_soup, and place it in the basket!")
    assert t.shape == (24,) and t.dtype == np.int32
    assert np.array_equal(t, tokenizer.tokenize("pick up alphabet soup and place it in basket"))
    words = tokenizer.split_words("Pick up the alphabet_soup, and place it in the basket!")
    assert words == ["pick", "up", "alphabet", "soup", "and", "place", "it", "in", "basket"]
    pairs = t.reshape(12, 2)
    assert np.all(pairs[: len(words)] > 0) and np.all(pairs[len(words) :] == 0)
    assert np.all(t < tokenizer.VOCAB_SIZE)
    for empty in ("", "   ", "!!?", "the a an", "___"):
        assert np.array_equal(tokenizer.tokenize(empty), tokenizer.NULL_TOKENS)
    assert np.all(tokenizer.NULL_TOKENS == 0) and tokenizer.NULL_TOKENS.shape == (24,)
    assert tokenizer.is_null(tokenizer.tokenize_batch(["", "red"])).tolist() == [True, False]


def test_tokenizer_unknown_words_stems_and_truncation():
    a = tokenizer.tokenize("grasp the zorblax-9000 gizmo")  # unseen words still encode
    assert np.count_nonzero(a.reshape(12, 2)[:, 0]) == 4
    plural = tokenizer.tokenize("tomatoes").reshape(12, 2)[0]
    singular = tokenizer.tokenize("tomato").reshape(12, 2)[0]
    assert plural[0] != singular[0] and plural[1] == singular[1]  # shared stem id
    long = tokenizer.tokenize(" ".join(f"w{i}" for i in range(30)))
    assert np.count_nonzero(long.reshape(12, 2)[:, 0]) == 12
    batch = tokenizer.tokenize_batch(["red block", "", "blue block"])
    assert batch.shape == (3, 24) and batch.dtype == np.int32
    assert np.array_equal(batch[0], tokenizer.tokenize("red block"))
    with pytest.raises(TypeError):
        tokenizer.tokenize_batch("not a list")


def test_tokenizer_length_and_the_words_a_length_loses():
    text = (
        "put the book in the front compartment of the caddy and put the yellow and white mug "
        "to the right of the caddy"
    )  # CF-Long: 17 words without articles
    short, long = tokenizer.tokenize(text), tokenizer.tokenize(text, max_tokens=40)
    assert long.shape == (40,) and np.array_equal(long[:24], short)  # a longer one extends it
    assert np.count_nonzero(long.reshape(20, 2)[:, 0]) == 17
    assert tokenizer.lost_words(text) == ["mug", "to", "right", "of", "caddy"]
    assert tokenizer.lost_words(text, 40) == []
    batch = tokenizer.tokenize_batch([text, ""], max_tokens=40)
    assert batch.shape == (2, 40) and not batch[1].any()
    with pytest.raises(ValueError, match="multiple of 2"):
        tokenizer.tokenize(text, max_tokens=25)


def test_every_registered_instruction_fits_40_token_ids():
    from mjx_cf.scenes.registry import get_suite, list_suites

    texts = [t.instruction for s in list_suites() for t in get_suite(s)]
    assert all(not tokenizer.lost_words(t, 40) for t in texts)
    # at the default 24 ids, what is lost (the second target of two instructions among them)
    lost = {t: tokenizer.lost_words(t) for t in texts if tokenizer.lost_words(t)}
    assert ["on", "right", "plate"] in lost.values()


# --------------------------------------------------------------------------------- configs


def test_overrides_parse_and_reject_unknown_keys():
    cfg = config_lib.get_preset("tiny")
    cfg = config_lib.apply_overrides(
        cfg, ["model.d_model=64", "train.lr=1e-4", "model.head=flow", "model.use_language=false"]
    )
    assert cfg.model.d_model == 64 and cfg.train.lr == 1e-4 and cfg.model.head == "flow"
    assert cfg.model.use_language is False
    with pytest.raises(config_lib.ConfigError, match="model.d_model"):
        config_lib.apply_overrides(cfg, ["model.d_modle=3"])
    with pytest.raises(config_lib.ConfigError, match="'train'"):
        config_lib.apply_overrides(cfg, ["trian.steps=3"])
    with pytest.raises(config_lib.ConfigError, match="l1"):
        config_lib.apply_overrides(cfg, ["model.head=l2"])
    with pytest.raises(config_lib.ConfigError, match="expects int"):
        config_lib.apply_overrides(cfg, ["train.steps=many"])
    with pytest.raises(config_lib.ConfigError, match="divisible"):
        config_lib.apply_overrides(cfg, ["model.num_heads=5"])
    with pytest.raises(config_lib.ConfigError, match="preset"):
        config_lib.get_preset("tiyn")
    round_trip = config_lib.run_config_from_dict(json.loads(json.dumps(config_lib.to_dict(cfg))))
    assert round_trip == cfg


# ---------------------------------------------------------------------------------- models


def _obs(rng, b=B, num_present=3):
    arrays, _ = dataset_lib.make_synthetic_dataset(rng, b, num_objects=num_present)
    obs = {k: jnp.asarray(arrays[k]) for k in ("proprio", "objects", "object_mask")}
    return obs, jnp.asarray(arrays["tokens"]), arrays


@pytest.fixture(scope="module")
def models():
    """(head, use_language) -> (graphdef, params), plus one jitted apply for all."""
    out = {}
    for head in ("l1", "flow"):
        for use_language in (True, False):
            cfg = dataclasses.replace(TINY, head=head, use_language=use_language)
            out[head, use_language] = nnx.split(model_lib.make_model(cfg, jax.random.key(0)))
    return out


apply = jax.jit(model_lib.apply_chunk, static_argnums=0)


@pytest.mark.parametrize("head", ["l1", "flow"])
@pytest.mark.parametrize("use_language", [True, False])
def test_models_give_finite_chunks_and_shared_tree(models, head, use_language):
    graphdef, params = models[head, use_language]
    obs, tokens, _ = _obs(0)
    out = apply(graphdef, params, obs, tokens, jax.random.key(1))
    assert out.shape == (B, TINY.horizon, 7) and out.dtype == jnp.float32
    assert bool(jnp.all(jnp.isfinite(out))) and bool(jnp.all(jnp.abs(out) <= 1.0))
    # VLA and VA of one head share the tree (shapes and dtypes), so they can be stacked
    other = models[head, not use_language][1]
    assert jax.tree.structure(params) == jax.tree.structure(other)
    assert jax.tree.map(lambda a, b: a.shape == b.shape, params, other)
    if head == "l1" and use_language:
        stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), params, other)
        both = jax.vmap(lambda p: apply(graphdef, p, obs, tokens, jax.random.key(1)))(stacked)
        np.testing.assert_allclose(np.asarray(both[0]), np.asarray(out), atol=1e-6)


@pytest.mark.parametrize("head", ["l1", "flow"])
def test_null_instruction_and_masked_objects(models, head):
    obs, tokens, _ = _obs(1)
    null = jnp.zeros_like(tokens)
    rng = jax.random.key(3)
    vla_g, vla_p = models[head, True]
    cond = apply(vla_g, vla_p, obs, tokens, rng)
    uncond = apply(vla_g, vla_p, obs, null, rng)
    assert bool(jnp.all(jnp.isfinite(uncond)))
    assert float(jnp.max(jnp.abs(cond - uncond))) > 1e-4  # the VLA reads language
    va_g, va_p = models[head, False]
    a = apply(va_g, va_p, obs, tokens, rng)
    other_text = jnp.asarray(tokenizer.tokenize_batch(["open the drawer"] * B))
    assert np.array_equal(np.asarray(a), np.asarray(apply(va_g, va_p, obs, other_text, rng)))
    assert np.array_equal(np.asarray(a), np.asarray(apply(va_g, va_p, obs, null, rng)))
    # a VA's params under the VLA's graphdef with null tokens are that VA (guidance stacks them)
    assert np.array_equal(np.asarray(a), np.asarray(apply(vla_g, va_p, obs, null, rng)))
    # nothing present and no language: still finite
    empty = dict(
        obs, objects=jnp.zeros_like(obs["objects"]), object_mask=jnp.zeros_like(obs["object_mask"])
    )
    out = apply(vla_g, vla_p, empty, null, rng)
    assert bool(jnp.all(jnp.isfinite(out)))
    if head == "l1":
        grad_fn = jax.jit(
            jax.grad(lambda p: model_lib.apply_chunk(vla_g, p, empty, null, rng).sum())
        )
        grads = grad_fn(vla_p)
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree.leaves(grads))


def test_masked_object_features_are_ignored(models):
    graphdef, params = models["l1", True]
    obs, tokens, _ = _obs(2)
    noise = jax.random.normal(jax.random.key(0), obs["objects"].shape)
    junk = jnp.where(obs["object_mask"][..., None], obs["objects"], noise)
    a = apply(graphdef, params, obs, tokens, jax.random.key(0))
    b = apply(graphdef, params, dict(obs, objects=junk), tokens, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)


def test_policy_fn_matches_batched_apply_and_flow_api(models):
    obs, tokens, _ = _obs(3)
    rng = jax.random.key(5)
    l1_graphdef, l1_params = models["l1", True]
    fn = model_lib.policy_fn(l1_graphdef, l1_params)
    singles = jax.jit(jax.vmap(fn, in_axes=(None, 0, 0, None)))(l1_params, obs, tokens, rng)
    batched = apply(l1_graphdef, l1_params, obs, tokens, rng)
    assert singles.shape == (B, TINY.horizon, 7)
    np.testing.assert_allclose(np.asarray(singles), np.asarray(batched), atol=1e-5)

    graphdef, params = models["flow", True]

    # encode / velocity / flow_sample compose to apply_chunk (the guidance path)
    @jax.jit
    def manual(params, obs, tokens, rng):
        ctx = model_lib.encode(graphdef, params, obs, tokens)
        x0 = jax.random.normal(rng, (B, TINY.horizon, 7))
        x1 = model_lib.flow_sample(
            lambda x, t: model_lib.velocity(graphdef, params, ctx, x, t), x0, TINY.flow_steps
        )
        return jnp.clip(x1, -1, 1)

    np.testing.assert_allclose(
        np.asarray(manual(params, obs, tokens, rng)),
        np.asarray(apply(graphdef, params, obs, tokens, rng)),
        atol=1e-5,
    )
    assert model_lib.encode(graphdef, params, obs, tokens).shape == (B, TINY.context_dim)
    with pytest.raises(ValueError, match="batched"):
        model_lib.apply_chunk(graphdef, params, jax.tree.map(lambda x: x[0], obs), tokens[0], rng)
    with pytest.raises(ValueError, match="flow-head"):
        model_lib.velocity(l1_graphdef, l1_params, jnp.zeros((B, TINY.context_dim)), batched, 0.5)
    # instructions tokenized at another length: the error names the model's length and the fix
    short = tokens[:, : TINY.max_tokens - 2]
    with pytest.raises(ValueError, match=f"reads {TINY.max_tokens} ids .*tokens_for"):
        model_lib.apply_chunk(graphdef, params, obs, short, rng)


def test_flow_sample_is_exact_euler():
    # constant velocity c: x1 = x0 + c; linear-in-time v = t: x1 = x0 + sum_k (k/K) / K
    x0 = jnp.ones((2, 3))
    out = model_lib.flow_sample(lambda x, t: jnp.full_like(x, 2.0), x0, 4)
    np.testing.assert_allclose(np.asarray(out), 3.0, atol=1e-6)
    out = model_lib.flow_sample(lambda x, t: jnp.full_like(x, t), x0, 4)
    np.testing.assert_allclose(np.asarray(out), 1.0 + (0 + 1 + 2 + 3) / 16, atol=1e-6)


def test_to_state_round_trip(models):
    graphdef, params = models["l1", True]
    pure = model_lib.to_pure_dict(params)
    state = model_lib.to_state(TINY, pure)
    assert jax.tree.structure(state) == jax.tree.structure(params)
    assert all(
        jax.tree.leaves(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), state, params))
    )


# ------------------------------------------------------------------------------------ LoRA


def test_lora_merge_keeps_tree_and_is_identity_at_init(models):
    graphdef, params = models["l1", True]
    lora = lora_lib.init_lora(params, 4, jax.random.key(0))
    targets = lora_lib.lora_targets(params)
    assert targets and all(names[-1] == "kernel" for names in targets)
    assert ("word_embed", "embedding") not in targets
    merged = lora_lib.merge_lora(params, lora)
    assert jax.tree.structure(merged) == jax.tree.structure(params)
    same = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), merged, params)
    assert all(jax.tree.leaves(same))
    # non-zero adapters change exactly the adapted kernels by a @ b
    lora = jax.tree.map(lambda x: x + 0.1, lora)
    merged = lora_lib.merge_lora(model_lib.to_pure_dict(params), lora)
    path = ("blocks", 0, "attn", "query", "kernel")
    k0 = model_lib.to_pure_dict(params)
    for p in path:
        k0 = k0[p]
    k1 = merged
    for p in path:
        k1 = k1[p]
    ab = lora["blocks"]["0"]["attn"]["query"]["kernel"]
    np.testing.assert_allclose(np.asarray(k1 - k0), np.asarray(ab["a"] @ ab["b"]), atol=1e-6)
    np.testing.assert_array_equal(
        np.asarray(merged["word_embed"]["embedding"]),
        np.asarray(model_lib.to_pure_dict(params)["word_embed"]["embedding"]),
    )
    obs, tokens, _ = _obs(4)
    merged_state = lora_lib.merge_lora(params, lora)  # same container type as the input
    assert jax.tree.structure(merged_state) == jax.tree.structure(params)
    out = apply(graphdef, merged_state, obs, tokens, jax.random.key(0))
    assert bool(jnp.all(jnp.isfinite(out)))
    assert not np.allclose(
        np.asarray(out), np.asarray(apply(graphdef, params, obs, tokens, jax.random.key(0)))
    )


# --------------------------------------------------------------------------------- dataset


def test_dataset_round_trip_and_validation(tmp_path):
    arrays, manifest = dataset_lib.make_synthetic_dataset(0, 32, horizon=6)
    path = dataset_lib.save_dataset(tmp_path / "demo", arrays, manifest)
    ds = dataset_lib.load_dataset(path)
    assert ds.num_samples == 32 and ds.horizon == 6 and ds.manifest == manifest
    for k, v in arrays.items():
        np.testing.assert_array_equal(ds.arrays[k], v)
        assert ds.arrays[k].dtype == v.dtype
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no temp dirs left
    with pytest.raises(dataset_lib.DatasetError, match="exists"):
        dataset_lib.save_dataset(path, arrays, manifest)
    dataset_lib.save_dataset(path, arrays, manifest, overwrite=True)

    bad = dict(arrays, objects=arrays["objects"][:, :9])
    with pytest.raises(dataset_lib.DatasetError, match=r"'objects'.*\(32, 10, 16\).*\(32, 9, 16\)"):
        dataset_lib.save_dataset(tmp_path / "bad", bad, manifest)
    with pytest.raises(dataset_lib.DatasetError, match="'tokens'.*int32.*int64"):
        dataset_lib.validate_arrays(dict(arrays, tokens=arrays["tokens"].astype(np.int64)))
    with pytest.raises(dataset_lib.DatasetError, match="missing keys.*action_mask"):
        dataset_lib.validate_arrays({k: v for k, v in arrays.items() if k != "action_mask"})
    with pytest.raises(dataset_lib.DatasetError, match="num_samples"):
        dataset_lib.validate_manifest(dict(manifest, num_samples=31), 32, 6)
    with pytest.raises(dataset_lib.DatasetError, match="not a dataset"):
        dataset_lib.load_dataset(tmp_path)


def test_synthetic_expert_targets_the_named_colour():
    arrays, manifest = dataset_lib.make_synthetic_dataset(1, 64)
    names = list(dataset_lib.SYNTHETIC_COLOURS)
    assert len(manifest["tasks"]) == len(names)
    for i in range(64):
        rgb = np.array(dataset_lib.SYNTHETIC_COLOURS[names[arrays["task_id"][i]]])
        slots = np.flatnonzero(arrays["object_mask"][i])
        target = slots[np.argmin(np.abs(arrays["objects"][i, slots, 8:11] - rgb).sum(-1))]
        expected = dataset_lib.expert_chunk(
            arrays["proprio"][i, :3], arrays["objects"][i, target, :3], 8
        )
        np.testing.assert_allclose(arrays["actions"][i], expected, atol=1e-6)
        text = names[arrays["task_id"][i]]
        word = tokenizer.tokenize(text)[0]
        assert word in arrays["tokens"][i].reshape(12, 2)[:, 0]
    assert np.all(np.abs(arrays["actions"]) <= 1.0)
    assert not arrays["action_mask"].all() and arrays["action_mask"][:, 0].all()
