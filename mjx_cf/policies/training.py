"""Training of policies: optax AdamW + cosine schedule + clipping, weight EMA, orbax checkpoints.

Determinism: the batch and the loss noise of step ``s`` come from
``fold_in(fold_in(key(seed), DATA_STREAM), s)``, so a run resumed from a checkpoint at step
``k`` reaches bit-identical params to an uninterrupted run (same device and compiled program).

Variants (``train.variant``; it also decides ``model.use_language``):

* ``vla``: language always on.
* ``vla_dropout`` (R2): each example's instruction becomes the null instruction with prob
  ``train.language_dropout``.
* ``va``: VA prior (``use_language=False``), trained on the same data.
* ``va_lora`` (R4): a VA made by training rank-``model.lora_rank`` adapters on the ``--init``
  VLA's weights with language dropped; checkpoints hold the merged weights (VLA tree).

With ``init`` any variant starts from a checkpoint's EMA weights (``va`` + ``init`` = R5, full
fine-tuning); ``model.lora_rank > 0`` trains adapters instead of all weights.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct
from tqdm.auto import tqdm

from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies import config as config_lib
from mjx_cf.policies import dataset as dataset_lib
from mjx_cf.policies import lora as lora_lib
from mjx_cf.policies import model as model_lib
from mjx_cf.policies.config import ConfigError, ModelConfig, RunConfig, TrainConfig

INIT_STREAM, DATA_STREAM, LORA_STREAM = 0, 1, 2
BATCH_KEYS = ("proprio", "objects", "object_mask", "tokens", "actions", "action_mask")
# fields that shape the parameter tree; must agree with an --init checkpoint
ARCH_FIELDS = ("d_model", "num_layers", "num_heads", "horizon", "head", "vocab_size",
               "max_tokens", "num_tokens", "num_features", "mlp_ratio")  # fmt: skip
EvalFn = Callable[[nnx.GraphDef, nnx.State], dict[str, float]]


@struct.dataclass
class TrainState:
    """Everything a train step changes (pure dict pytrees).

    Attributes:
      step: ``i32[]`` steps taken.
      params: trainable weights: the model's params, or the LoRA adapters of a LoRA run.
      ema_params: EMA of ``params``.
      opt_state: optax state of ``params``.
      base_params: frozen base weights of a LoRA run, else None.
    """

    step: jax.Array
    params: Any
    ema_params: Any
    opt_state: Any
    base_params: Any = None

    def policy_params(self, use_ema: bool = True, lora_scale: float = 1.0):
        """Model params (pure dict) of this state; LoRA adapters merged into the base."""
        params = self.ema_params if use_ema else self.params
        if self.base_params is None:
            return params
        return lora_lib.merge_lora(self.base_params, params, lora_scale)


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """What ``train`` returns: the resolved config, the model and its EMA params."""

    config: RunConfig
    graphdef: nnx.GraphDef
    params: nnx.State
    state: TrainState
    run_dir: Path


# --------------------------------------------------------------------------------------------
# config resolution


def resolve_run_config(config: RunConfig, init_model: ModelConfig | None = None) -> RunConfig:
    """Applies the variant to the model config and checks the combination.

    Args:
      config: requested config.
      init_model: the model config of the ``--init`` checkpoint, if any.

    Returns:
      The config that is trained and saved (``use_language`` set by the variant).
    """
    model, train_cfg = config.model, config.train
    variant = train_cfg.variant
    model = dataclasses.replace(model, use_language=variant in ("vla", "vla_dropout"))
    if variant == "va_lora":
        if init_model is None:
            raise ConfigError(
                "variant 'va_lora' adapts a VLA checkpoint: pass --init <VLA run dir>"
            )
        if model.lora_rank == 0:
            raise ConfigError(
                "variant 'va_lora' trains low-rank adapters: set model.lora_rank > 0 "
                "(e.g. --set model.lora_rank=8)"
            )
    if model.lora_rank > 0 and init_model is None:
        raise ConfigError(
            f"model.lora_rank={model.lora_rank} adapts pretrained weights: pass --init <run dir>, "
            "or set model.lora_rank=0 to train from scratch"
        )
    if variant == "vla_dropout" and train_cfg.language_dropout <= 0.0:
        raise ConfigError("variant 'vla_dropout' needs train.language_dropout > 0 (e.g. 0.15)")
    if init_model is not None:
        diffs = [
            f"model.{f}={getattr(model, f)!r} vs {getattr(init_model, f)!r}"
            for f in ARCH_FIELDS
            if getattr(model, f) != getattr(init_model, f)
        ]
        if diffs:
            raise ConfigError(
                "the model config does not match the --init checkpoint (requested vs init): "
                + ", ".join(diffs)
                + "; drop those overrides (make_run_config(init=...) starts from the init's config)"
            )
    return RunConfig(model=model, train=train_cfg)


def make_run_config(
    preset: str = "default",
    variant: str | None = None,
    overrides: tuple[str, ...] | list[str] = (),
    init: str | os.PathLike | None = None,
) -> RunConfig:
    """Preset + variant + dotted overrides; with ``init``, the model section is the init's.

    Args:
      preset: ``tiny`` | ``default`` | ``large``.
      variant: sets ``train.variant`` when given.
      overrides: ``["model.d_model=64", "train.steps=500"]``.
      init: a checkpoint whose model config replaces the preset's (keeping its ``lora_rank``).

    Returns:
      A ``RunConfig`` (not yet resolved by ``resolve_run_config``).
    """
    config = config_lib.get_preset(preset)
    if init is not None:
        _, _, metadata = ckpt.read_metadata(init)
        init_model = ckpt.run_config_of(metadata).model
        config = dataclasses.replace(
            config, model=dataclasses.replace(init_model, lora_rank=config.model.lora_rank)
        )
    if variant is not None:
        config = config_lib.apply_overrides(config, [f"train.variant={variant}"])
    return config_lib.apply_overrides(config, list(overrides))


# --------------------------------------------------------------------------------------------
# optimisation


def make_schedule(train_cfg: TrainConfig) -> optax.Schedule:
    """Linear warmup to ``lr`` then cosine decay to ``lr * final_lr_ratio`` at ``steps``."""
    warmup = min(train_cfg.warmup_steps, train_cfg.steps - 1)
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=train_cfg.lr,
        warmup_steps=warmup,
        decay_steps=train_cfg.steps,
        end_value=train_cfg.lr * train_cfg.final_lr_ratio,
    )


def make_optimizer(train_cfg: TrainConfig) -> optax.GradientTransformation:
    """``clip_by_global_norm`` then AdamW (decoupled decay on all weights), on the flat vector.

    ``optax.flatten`` runs the update on one concatenated vector: the same numbers as per-leaf
    AdamW, at a fraction of the compile time (one fused update instead of one per leaf).
    """
    return optax.flatten(
        optax.chain(
            optax.clip_by_global_norm(train_cfg.clip_norm),
            optax.adamw(make_schedule(train_cfg), weight_decay=train_cfg.weight_decay),
        )
    )


def ema_decay_at(train_cfg: TrainConfig, step: jax.Array) -> jax.Array:
    """EMA decay ramp ``min(ema_decay, (1 + step) / (10 + step))``."""
    step = jnp.asarray(step, jnp.float32)
    return jnp.minimum(train_cfg.ema_decay, (1.0 + step) / (10.0 + step))


def drop_language(tokens: jax.Array, rng: jax.Array, prob: float) -> jax.Array:
    """Replaces each row of ``tokens i32[B, L]`` by the null instruction with prob ``prob``."""
    drop = jax.random.bernoulli(rng, prob, (tokens.shape[0],))
    return jnp.where(drop[:, None], jnp.zeros_like(tokens), tokens)


def init_train_state(config: RunConfig, params: Any, rng: jax.Array) -> TrainState:
    """A step-0 train state.

    Args:
      config: resolved run config.
      params: initial model params (``nnx.State`` or pure dict); with ``model.lora_rank > 0``
        they become the frozen base and the trainables are fresh adapters.
      rng: key for LoRA adapter init.
    """
    params = model_lib.to_pure_dict(params)
    base = None
    if config.model.lora_rank > 0:
        base, params = params, lora_lib.init_lora(params, config.model.lora_rank, rng)
    tx = make_optimizer(config.train)
    return TrainState(
        step=jnp.zeros((), jnp.int32),
        params=params,
        ema_params=jax.tree.map(jnp.copy, params),
        opt_state=tx.init(params),
        base_params=base,
    )


def make_train_step(graphdef: nnx.GraphDef, config: RunConfig):
    """The pure train step of a run.

    Returns:
      ``train_step(state, batch, rng) -> (state, metrics)``; ``batch`` has ``BATCH_KEYS``
      (``f32[B, ...]`` as in ``model.loss_fn``), ``rng`` the step's key, ``metrics`` scalars
      ``loss``, ``l1``, ``grad_norm``, ``lr``.
    """
    train_cfg = config.train
    tx = make_optimizer(train_cfg)
    schedule = make_schedule(train_cfg)
    lora = config.model.lora_rank > 0

    def train_step(state: TrainState, batch: dict[str, jax.Array], rng: jax.Array):
        drop_rng, loss_rng = jax.random.split(rng)
        if train_cfg.variant == "vla_dropout":
            batch = dict(
                batch, tokens=drop_language(batch["tokens"], drop_rng, train_cfg.language_dropout)
            )

        def objective(trainable):
            params = lora_lib.merge_lora(state.base_params, trainable) if lora else trainable
            return model_lib.loss_fn(graphdef, params, batch, loss_rng)

        (loss, aux), grads = jax.value_and_grad(objective, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        decay = ema_decay_at(train_cfg, state.step)
        ema = jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema_params, params)
        metrics = {
            "loss": loss,
            "l1": aux["l1"],
            "grad_norm": optax.tree.norm(grads),
            "lr": schedule(state.step),
        }
        new_state = state.replace(
            step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state
        )
        return new_state, metrics

    return train_step


def sample_batch(
    data: dict[str, jax.Array], rng: jax.Array, batch_size: int
) -> dict[str, jax.Array]:
    """``batch_size`` rows drawn uniformly with replacement from device arrays ``data``."""
    n = data["proprio"].shape[0]
    idx = jax.random.randint(rng, (batch_size,), 0, n)
    return {k: jnp.take(v, idx, axis=0) for k, v in data.items()}


@functools.lru_cache(maxsize=16)
def jitted_train_step(graphdef: nnx.GraphDef, config: RunConfig):
    """``step(state, data, data_key) -> (state, metrics)``: the jitted step ``train`` runs.

    Draws the batch from device arrays ``data`` with ``fold_in(data_key, state.step)``, then one
    ``train_step``; ``state`` is donated. Cached per (graphdef, config), so repeated or resumed
    runs of one config (and benchmarks) share a compile.
    """
    train_step = make_train_step(graphdef, config)
    batch_size = config.train.batch_size

    def step(state, data, data_key):
        rng = jax.random.fold_in(data_key, state.step)
        batch_rng, step_rng = jax.random.split(rng)
        return train_step(state, sample_batch(data, batch_rng, batch_size), step_rng)

    return jax.jit(step, donate_argnums=0)


# --------------------------------------------------------------------------------------------
# the run


def device_data(dataset: dataset_lib.Dataset, model_cfg: ModelConfig) -> dict[str, jax.Array]:
    """The training arrays on device, chunks cut to the model horizon; checks token ids."""
    if dataset.horizon < model_cfg.horizon:
        raise ConfigError(
            f"model.horizon={model_cfg.horizon} exceeds the dataset's chunk length H={dataset.horizon}; "
            f"set model.horizon <= {dataset.horizon} or regenerate the data"
        )
    arrays = dict(dataset.arrays)
    if arrays["tokens"].shape[1] != model_cfg.max_tokens:  # corpora store the default length
        arrays["tokens"] = dataset_lib.tokens_at(
            dataset, model_cfg.max_tokens, model_cfg.vocab_size
        )
    arrays["actions"] = arrays["actions"][:, : model_cfg.horizon]
    arrays["action_mask"] = arrays["action_mask"][:, : model_cfg.horizon]
    max_id = int(arrays["tokens"].max(initial=0))
    if max_id >= model_cfg.vocab_size or int(arrays["tokens"].min(initial=0)) < 0:
        raise ConfigError(
            f"dataset token ids reach {max_id} but model.vocab_size={model_cfg.vocab_size}; "
            "tokenize with the same vocab_size as the model"
        )
    return {k: jnp.asarray(arrays[k]) for k in BATCH_KEYS}


def data_summary(dataset: dataset_lib.Dataset, path: str | os.PathLike | None) -> dict:
    """Dataset description stored with checkpoints (``fingerprint`` is checked on resume)."""
    m = dataset.manifest
    blob = json.dumps(
        {k: m[k] for k in ("num_samples", "horizon", "data_config", "tasks")}, sort_keys=True
    )
    return {
        "path": None if path is None else str(Path(path).absolute()),
        "num_samples": dataset.num_samples,
        "horizon": dataset.horizon,
        "data_config": m["data_config"],
        "tasks": m["tasks"],
        "fingerprint": f"{zlib.crc32(blob.encode()):08x}",
    }


def _train_item(state: TrainState) -> dict[str, Any]:
    item = {"step": state.step, "opt_state": state.opt_state}
    if state.base_params is not None:
        item.update(lora=state.params, ema_lora=state.ema_params, base=state.base_params)
    return item


def _checkpoint_items(state: TrainState) -> dict[str, Any]:
    policy = {"params": state.policy_params(False), "ema_params": state.policy_params(True)}
    return {"policy": policy, "train": _train_item(state)}


def restore_state(root: Path, step: int, config: RunConfig) -> TrainState:
    """The full train state of a run's checkpoint step (LoRA runs: adapters, EMA and base)."""
    _, abstract_model = model_lib.abstract_params(config.model)
    abstract = jax.eval_shape(
        lambda p: init_train_state(config, p, jax.random.key(0)),
        model_lib.to_pure_dict(abstract_model),
    )
    if abstract.base_params is not None:  # LoRA: the policy item is derived, the train item is all
        t = ckpt.restore_items(root, step, {"train": _train_item(abstract)})["train"]
        return TrainState(t["step"], t["lora"], t["ema_lora"], t["opt_state"], t["base"])
    r = ckpt.restore_items(root, step, _checkpoint_items(abstract))
    t, p = r["train"], r["policy"]
    return TrainState(t["step"], p["params"], p["ema_params"], t["opt_state"])


def _log(path: Path, record: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")


def _truncate_metrics(path: Path, step: int) -> None:
    # drop records an interrupted run wrote after the checkpoint we resume from
    if not path.is_file():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    path.write_text("".join(ln + "\n" for ln in lines if json.loads(ln).get("step", 0) <= step))


def train(
    config: RunConfig | None,
    data: str | os.PathLike | dataset_lib.Dataset,
    run_dir: str | os.PathLike,
    *,
    init: str | os.PathLike | None = None,
    resume: bool = False,
    overwrite: bool = False,
    eval_fn: EvalFn | None = None,
    until_step: int | None = None,
    progress: bool = True,
) -> TrainResult:
    """Trains (or resumes) one run and checkpoints it into ``run_dir``.

    Args:
      config: the run config; on ``resume`` None means "the stored one" (a given config must
        equal it).
      data: a dataset directory or a loaded ``Dataset``.
      run_dir: output directory (see ``checkpoint`` module doc).
      init: checkpoint to start from (EMA weights); required by ``va_lora``.
      resume: continue the run in ``run_dir`` from its latest checkpoint.
      overwrite: replace an existing run in ``run_dir``.
      eval_fn: ``eval_fn(graphdef, ema_params) -> dict`` called every ``train.eval_interval``
        steps; its scalars are logged as ``eval/<name>``.
      until_step: stop (and checkpoint) at this step instead of ``train.steps``; the schedule
        still spans ``train.steps``, so a later ``resume`` continues the same run.
      progress: show a tqdm bar.

    Returns:
      ``TrainResult`` with the EMA params of the final state.
    """
    run_dir = Path(run_dir)
    dataset = data if isinstance(data, dataset_lib.Dataset) else dataset_lib.load_dataset(data)
    data_path = None if isinstance(data, dataset_lib.Dataset) else data
    summary = data_summary(dataset, data_path)
    ckpt.prepare_run_dir(run_dir, resume=resume, overwrite=overwrite)
    root = run_dir / ckpt.CHECKPOINT_DIR

    if resume:
        _, step, metadata = ckpt.read_metadata(run_dir)
        stored = ckpt.run_config_of(metadata)
        requested = None
        if config is not None:
            requested = resolve_run_config(config, stored.model if metadata.get("init") else None)
        if requested is not None and requested != stored:
            diffs = _config_diff(stored, requested)
            raise ckpt.CheckpointError(
                f"--resume: the requested config differs from the run's ({'; '.join(diffs)}); "
                "drop the overrides or start a new run"
            )
        if metadata["data"].get("fingerprint") != summary["fingerprint"]:
            raise ckpt.CheckpointError(
                f"--resume: dataset differs from the run's (fingerprint {summary['fingerprint']} vs "
                f"{metadata['data'].get('fingerprint')}, N={summary['num_samples']} vs "
                f"{metadata['data'].get('num_samples')}); resume with the original --data"
            )
        config, init_path = stored, metadata.get("init")
        graphdef, _ = model_lib.abstract_params(config.model)
        state = restore_state(root, step, config)
        _truncate_metrics(run_dir / ckpt.METRICS_FILE, step)
    else:
        if config is None:
            raise ConfigError("train() needs a config unless resume=True")
        init_params, init_model = None, None
        if init is not None:
            init_model, _, init_params = ckpt.load_policy(init)
        config = resolve_run_config(config, init_model)
        init_path = None if init is None else str(Path(init).absolute())
        root_key = jax.random.key(config.train.seed)
        model = model_lib.make_model(config.model, jax.random.fold_in(root_key, INIT_STREAM))
        graphdef, params = nnx.split(model)
        if init_params is not None:
            params = init_params
        state = init_train_state(config, params, jax.random.fold_in(root_key, LORA_STREAM))

    metadata = {
        "format_version": ckpt.FORMAT_VERSION,
        "run": config_lib.to_dict(config),
        "data": summary,
        "init": init_path,
        "created_by": "mjx_cf.policies.training.train",
    }
    if not resume:
        (run_dir / ckpt.CONFIG_FILE).write_text(json.dumps(metadata, indent=2, sort_keys=True))

    train_cfg = config.train
    data_arrays = device_data(dataset, config.model)
    data_key = jax.random.fold_in(jax.random.key(train_cfg.seed), DATA_STREAM)
    step_fn = jitted_train_step(graphdef, config)
    manager = ckpt.make_manager(root, max_to_keep=train_cfg.max_to_keep)
    metrics_path = run_dir / ckpt.METRICS_FILE
    start = int(state.step)
    end = train_cfg.steps if until_step is None else min(until_step, train_cfg.steps)

    def save(step: int) -> None:
        if step not in manager.all_steps():
            ckpt.save_items(manager, step, _checkpoint_items(state), dict(metadata, step=step))

    bar = tqdm(total=train_cfg.steps, initial=start, disable=not progress, desc=train_cfg.variant)
    t_last, s_last = time.perf_counter(), start
    try:
        for s in range(start + 1, end + 1):
            state, metrics = step_fn(state, data_arrays, data_key)
            bar.update(1)
            if s % train_cfg.log_interval == 0 or s == end:
                record = {k: float(v) for k, v in jax.device_get(metrics).items()}
                now = time.perf_counter()
                record["steps_per_s"] = (s - s_last) / max(now - t_last, 1e-9)
                t_last, s_last = now, s
                bar.set_postfix(loss=f"{record['loss']:.4f}", sps=f"{record['steps_per_s']:.1f}")
                _log(metrics_path, {"step": s, **record})
            if s % train_cfg.save_interval == 0 or s == end:
                save(s)
            if eval_fn is not None and train_cfg.eval_interval and s % train_cfg.eval_interval == 0:
                params = model_lib.to_state(config.model, state.policy_params())
                scores = eval_fn(graphdef, params)
                _log(
                    metrics_path, {"step": s, **{f"eval/{k}": float(v) for k, v in scores.items()}}
                )
        if end > start:
            save(end)
    finally:
        bar.close()
        manager.close()
    params = model_lib.to_state(config.model, state.policy_params())
    return TrainResult(
        config=config, graphdef=graphdef, params=params, state=state, run_dir=run_dir
    )


def _config_diff(a: RunConfig, b: RunConfig) -> list[str]:
    out = []
    for section in ("model", "train"):
        da, db = dataclasses.asdict(getattr(a, section)), dataclasses.asdict(getattr(b, section))
        out += [
            f"{section}.{k}: run has {da[k]!r}, requested {db[k]!r}" for k in da if da[k] != db[k]
        ]
    return out or ["(configs differ only after variant resolution)"]


def read_metrics(run_dir: str | os.PathLike) -> list[dict]:
    """The records of ``metrics.jsonl``."""
    path = Path(run_dir) / ckpt.METRICS_FILE
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


__all__ = [
    "TrainState", "TrainResult", "train", "make_run_config", "resolve_run_config", "make_train_step",
    "make_optimizer", "make_schedule", "init_train_state", "sample_batch", "drop_language",
    "device_data", "read_metrics",
]  # fmt: skip
