"""Frozen configs for policies and training, named presets and dotted CLI overrides.

Everything here is static (hashable, part of the compiled program): changing a field recompiles.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from typing import Any, Literal

from mjx_cf.policies import tokenizer

HEADS = ("l1", "flow")
VARIANTS = ("vla", "vla_dropout", "va", "va_lora")
PRESETS = ("tiny", "default", "large")


class ConfigError(ValueError):
    """An invalid config value, unknown key or inconsistent combination."""


def _close(name: str, options) -> str:
    match = difflib.get_close_matches(name, list(options), n=1, cutoff=0.5)
    return f" Did you mean {match[0]!r}?" if match else ""


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture of a policy (VLA, VA prior and their variants share one parameter tree).

    Attributes:
      d_model: token width.
      num_layers: transformer blocks over ``[proprio, objects, language]``.
      num_heads: attention heads (``d_model % num_heads == 0``).
      horizon: action chunk length ``H``.
      head: ``'l1'`` (regression, tanh) or ``'flow'`` (rectified-flow velocity net).
      flow_steps: Euler steps ``K`` when sampling the flow head.
      use_language: False makes a VA prior: the language stream always receives the null
        instruction; the parameter tree stays identical to the VLA's.
      vocab_size: hash buckets per token id stream (must match ``tokenizer.VOCAB_SIZE``).
      max_tokens: instruction length (``tokenizer.MAX_TOKENS``).
      num_tokens: object tokens ``T``.
      num_features: features per object token ``F``.
      lora_rank: rank of LoRA adapters when fine-tuning from ``--init`` (0 = full fine-tuning).
        Adapters are merged into the dense kernels, so the tree never changes.
      mlp_ratio: hidden width of the transformer MLPs, in units of ``d_model``.
    """

    d_model: int = 64
    num_layers: int = 2
    num_heads: int = 4
    horizon: int = 8
    head: Literal["l1", "flow"] = "l1"
    flow_steps: int = 10
    use_language: bool = True
    vocab_size: int = tokenizer.VOCAB_SIZE
    max_tokens: int = tokenizer.MAX_TOKENS
    num_tokens: int = 10
    num_features: int = 16
    lora_rank: int = 0
    mlp_ratio: int = 4

    def __post_init__(self):
        if self.head not in HEADS:
            raise ConfigError(
                f"model.head={self.head!r} is not one of {HEADS}.{_close(self.head, HEADS)}"
            )
        for name in ("d_model", "num_layers", "num_heads", "horizon", "flow_steps", "mlp_ratio"):
            if getattr(self, name) < 1:
                raise ConfigError(f"model.{name} must be >= 1, got {getattr(self, name)}")
        if self.d_model % self.num_heads:
            raise ConfigError(
                f"model.d_model={self.d_model} is not divisible by model.num_heads={self.num_heads}"
            )
        if self.max_tokens % tokenizer.IDS_PER_WORD:
            raise ConfigError(
                f"model.max_tokens={self.max_tokens} must be a multiple of {tokenizer.IDS_PER_WORD} "
                "(word id, stem id pairs; see policies/tokenizer.py)"
            )
        if self.lora_rank < 0:
            raise ConfigError(f"model.lora_rank must be >= 0, got {self.lora_rank}")

    @property
    def num_words(self) -> int:
        return self.max_tokens // tokenizer.IDS_PER_WORD

    @property
    def context_dim(self) -> int:
        """Width ``C`` of the pooled context returned by ``encode``."""
        return 2 * self.d_model


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping of one training run.

    Attributes:
      variant: ``vla`` (language always on), ``vla_dropout`` (R2: language replaced by the null
        instruction with prob ``language_dropout`` per example), ``va`` (VA prior, language never
        seen), ``va_lora`` (R4: VA adapters on a VLA checkpoint given by ``--init``; needs
        ``model.lora_rank > 0``).
      batch_size, steps, lr, warmup_steps: AdamW with linear warmup and cosine decay to
        ``lr * final_lr_ratio``.
      weight_decay: AdamW's decoupled weight decay (all weights).
      clip_norm: global gradient-norm clip.
      ema_decay: EMA of the weights, ramped as ``min(ema_decay, (1 + step) / (10 + step))``.
      language_dropout: null-instruction prob, used by the ``vla_dropout`` variant only.
      seed: model init, batches (drawn from ``(seed, step)``) and loss noise.
      log_interval, eval_interval, save_interval: in steps; 0 disables eval.
      max_to_keep: checkpoints kept in the run dir.
    """

    variant: Literal["vla", "vla_dropout", "va", "va_lora"] = "vla"
    batch_size: int = 256
    steps: int = 20_000
    lr: float = 1e-3
    warmup_steps: int = 500
    final_lr_ratio: float = 0.1
    weight_decay: float = 1e-4
    clip_norm: float = 1.0
    ema_decay: float = 0.999
    language_dropout: float = 0.15
    seed: int = 0
    log_interval: int = 100
    eval_interval: int = 2_000
    save_interval: int = 2_000
    max_to_keep: int = 3

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ConfigError(
                f"train.variant={self.variant!r} is not one of {VARIANTS}.{_close(self.variant, VARIANTS)}"
            )
        for name in ("batch_size", "steps", "log_interval", "save_interval", "max_to_keep"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.warmup_steps < 0 or self.eval_interval < 0:
            raise ConfigError("train.warmup_steps and train.eval_interval must be >= 0")
        if not 0.0 <= self.language_dropout < 1.0:
            raise ConfigError(
                f"train.language_dropout must be in [0, 1), got {self.language_dropout}"
            )
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"train.ema_decay must be in [0, 1), got {self.ema_decay}")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Model + training config of one run (saved as JSON next to every checkpoint)."""

    model: ModelConfig = ModelConfig()
    train: TrainConfig = TrainConfig()


MODEL_PRESETS = {
    "tiny": ModelConfig(d_model=32, num_layers=1, num_heads=2, mlp_ratio=2),
    "default": ModelConfig(d_model=64, num_layers=2, num_heads=4),
    "large": ModelConfig(d_model=256, num_layers=6, num_heads=8),
}

TRAIN_PRESETS = {
    "tiny": TrainConfig(
        batch_size=64, steps=300, lr=3e-3, warmup_steps=20, log_interval=25, eval_interval=0,
        save_interval=100,
    ),
    "default": TrainConfig(),
    "large": TrainConfig(
        batch_size=1024, steps=100_000, lr=3e-4, warmup_steps=2_000, eval_interval=5_000,
        save_interval=5_000,
    ),
}  # fmt: skip


def get_preset(name: str) -> RunConfig:
    """Returns the named ``RunConfig`` preset (``tiny`` | ``default`` | ``large``)."""
    if name not in PRESETS:
        raise ConfigError(
            f"unknown preset {name!r}; choose one of {PRESETS}.{_close(name, PRESETS)}"
        )
    return RunConfig(model=MODEL_PRESETS[name], train=TRAIN_PRESETS[name])


def _parse_value(text: str, annotation: Any, key: str):
    origin = typing.get_origin(annotation)
    if origin is Literal:
        options = typing.get_args(annotation)
        if text not in options:
            raise ConfigError(f"{key}={text!r} is not one of {options}.{_close(text, options)}")
        return text
    if origin in (typing.Union, types.UnionType):  # Optional[...]
        if text.lower() in ("none", "null"):
            return None
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _parse_value(text, args[0], key)
    if annotation is bool:
        lowered = text.lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{key} expects a bool (true/false), got {text!r}")
    if origin is tuple:  # tuple[T, ...] from "a,b,c"
        (item_type, *_rest) = typing.get_args(annotation) or (str,)
        return tuple(
            _parse_value(part.strip(), item_type, key) for part in text.split(",") if part.strip()
        )
    if annotation in (int, float):
        try:
            value = float(text) if annotation is float else int(float(text))
        except ValueError:
            raise ConfigError(f"{key} expects {annotation.__name__}, got {text!r}") from None
        if annotation is int and float(text) != value:
            raise ConfigError(f"{key} expects an int, got {text!r}")
        return value
    return text


def apply_overrides(config, overrides: list[str] | tuple[str, ...]):
    """Applies dotted ``key=value`` overrides to a (nested) frozen dataclass config.

    Args:
      config: e.g. a ``RunConfig``.
      overrides: strings like ``"model.d_model=64"``, ``"train.steps=500"``.

    Returns:
      A new config of the same type (values parsed by the field's annotation, then validated).

    Raises:
      ConfigError: malformed item, unknown key (with a close-match suggestion) or bad value.
    """
    for item in overrides:
        if "=" not in item:
            raise ConfigError(
                f"override {item!r} is not of the form key=value (e.g. train.steps=500)"
            )
        key, text = item.split("=", 1)
        config = _set_path(config, key.strip().split("."), text.strip(), key.strip())
    return config


def _set_path(node, parts: list[str], text: str, full_key: str):
    hints = typing.get_type_hints(type(node))
    fields = {f.name: f for f in dataclasses.fields(node)}
    name = parts[0]
    if name not in fields:
        prefix = full_key[: len(full_key) - len(".".join(parts))]
        options = [prefix + f for f in fields]
        raise ConfigError(
            f"unknown config key {full_key!r}; valid keys here: {sorted(options)}."
            f"{_close(prefix + name, options)}"
        )
    current = getattr(node, name)
    if dataclasses.is_dataclass(current):
        if len(parts) == 1:
            raise ConfigError(
                f"{full_key!r} is a section; set one of its fields, e.g. {full_key}.<field>=..."
            )
        value = _set_path(current, parts[1:], text, full_key)
    else:
        if len(parts) > 1:
            raise ConfigError(
                f"{'.'.join(full_key.split('.')[: -len(parts) + 1])!r} is not a section"
            )
        value = _parse_value(text, hints[name], full_key)
    return dataclasses.replace(node, **{name: value})


def to_dict(config) -> dict:
    """Nested plain dict of a dataclass config (JSON-ready)."""
    return dataclasses.asdict(config)


def model_config_from_dict(d: dict) -> ModelConfig:
    return _from_dict(ModelConfig, d, "model")


def run_config_from_dict(d: dict) -> RunConfig:
    """Inverse of ``to_dict`` for ``RunConfig``; unknown keys raise ``ConfigError``."""
    extra = set(d) - {"model", "train"}
    if extra:
        raise ConfigError(f"unknown run-config sections {sorted(extra)}; expected 'model', 'train'")
    return RunConfig(
        model=_from_dict(ModelConfig, d.get("model", {}), "model"),
        train=_from_dict(TrainConfig, d.get("train", {}), "train"),
    )


def _from_dict(cls, d: dict, section: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in d if k not in names]
    if unknown:
        raise ConfigError(
            f"unknown {section} keys {unknown}.{_close(unknown[0], names)} "
            "(was the checkpoint written by a different mjx_cf version?)"
        )
    return cls(**d)
