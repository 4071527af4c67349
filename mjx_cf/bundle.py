"""Make the bundled checkpoints: ``python -m mjx_cf.bundle --work DIR [--preset default] [--export]``.

The recipe (the paper's, at toy scale), each stage a library call:

1. demos: the pretraining corpus (randomized layouts, language decides) and the finetuning corpus
   (LIBERO layouts with their in-domain tasks only, `lout_demos` per counterfactual task);
2. per head (l1, flow): ``pre`` = VLA pretrained on the randomized corpus (a
   ``pretrain_language_dropout`` share of its instructions nulled); then from ``pre``
   ``vla`` (finetuned VLA, language on but for a ``finetune_language_dropout`` share),
   ``va`` (R5: same finetune, language dropped),
   ``vla_dropout`` (R2: finetune with random language dropout), and from ``vla``
   ``va_lora`` (R4: LoRA adapters on the VLA with language dropped); with ``recovery_demos`` > 0,
   one DAgger round first: ``vla`` drives the start of recovery episodes the expert finishes
   (``data/recovery_<head>``), and ``vla_r1`` (exported as the VLA), ``va`` and ``vla_dropout``
   train on the demos plus those, ``va_lora`` from ``vla_r1``;
3. export each (EMA weights + config only; R4 as its adapters over the VLA's export) to
   ``<work>/export/<name>_<head>`` and, with ``--export``, into the package
   (``mjx_cf/checkpoints``, weights stored in ``--export-dtype``, R4 as ``--lora-storage``).

Every stage is skipped when its output exists (re-running continues a killed pipeline); demos are
cached per (bucket, episode length) group. With ``--jobs N`` the demo groups, then the heads, run
as N parallel worker processes sharing the device (compiles are host-bound, so this divides the
compile-dominated wall time on a GPU host with many cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax

from mjx_cf.data import demos
from mjx_cf.evaluate.sweep import CHECKPOINT_DIR
from mjx_cf.expert import expert as expert_lib
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies import config as config_lib
from mjx_cf.policies import training
from mjx_cf.policies.config import ConfigError

# what the package's copies store their weights in (`--export-dtype`): float16 halves the bundle;
# they load as float32, and its rounding changes a contact-rich rollout as another CPU's last bits
# do (docs/USAGE.md). It is the install step's, not the recipe's: runs and <work>/export keep
# float32. Bundles before 2026-12-18 (evening): float32
EXPORT_DTYPE = "float16"
# how the package stores the R4 VAs: their adapters over the installed VLA, or merged weights
LORA_STORAGE = ("adapters", "merged")
# recipe fields that set the first stage's ModelConfig field of the same name (0 = the preset's)
MODEL_KNOBS = ("d_model", "num_layers", "max_tokens")


@dataclasses.dataclass(frozen=True)
class BundleConfig:
    """Steps of each stage (model/optimiser sizes come from the policies preset)."""

    preset: str = "default"
    pretrain_steps: int = 8000
    finetune_steps: int = 4000
    lora_steps: int = 2000
    lora_rank: int = 8
    # share of pretraining examples whose instruction is the null instruction (0 = none): real
    # VLA pretraining mixes in episodes without a usable instruction (many Open-X datasets have
    # empty or generic ones), which makes the null instruction an in-distribution input
    pretrain_language_dropout: float = 0.0
    # share of the VLA's finetuning instructions replaced by the null instruction (0 = none): the
    # finetuning data then also shows the layout without a usable instruction, so the scene alone
    # is trained to predict the action (a V-only pathway, as in Tab. I's V-only rows). The VA
    # prior (R5) is unaffected
    finetune_language_dropout: float = 0.0
    # the null-instruction share of R2's finetuning (the language-dropout VLA that guidance uses as
    # both branches)
    r2_language_dropout: float = 0.15
    # seed of every training stage (initialisation, batch order, loss noise); the demos keep
    # `data.seed`. 0 = the bundled runs; others are replicate runs of one recipe on the same demos
    train_seed: int = 0
    # the policies' width and depth and their instruction length in token ids (0 = the
    # `preset`'s; at the default 24 ids = 12 words two LIBERO-10 / CF-Long instructions lose the
    # words naming their second target, `tokenizer.lost_words`). Set on the first stage of a chain
    # (pretraining, or finetuning with pretrain_steps=0); later stages take the model of the
    # checkpoint they start from
    d_model: int = 0
    num_layers: int = 0
    max_tokens: int = 0
    heads: tuple[str, ...] = ("l1", "flow")
    # one round of DAgger (0 = none, the paper's recipe): per head, the finetuned VLA drives the
    # first `recovery_takeover` share of `recovery_demos` episodes per in-domain task, the expert
    # finishes them (`demos.build_recovery`), and every finetuning stage (VLA, VA, R2; R4 from that
    # VLA) then trains on the demos plus the expert's part of those episodes, from `pre` again
    recovery_demos: int = 0
    recovery_takeover: tuple[float, float] = (0.1, 0.6)
    data: demos.DataConfig = demos.DataConfig()

    def __post_init__(self):
        if not isinstance(self.train_seed, int) or self.train_seed < 0:
            raise ConfigError(f"train_seed must be an integer >= 0, got {self.train_seed!r}")
        for name in MODEL_KNOBS:
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ConfigError(
                    f"{name} must be an integer >= 0 (0 = the {self.preset!r} policies preset's), "
                    f"got {v!r}"
                )
        self.model_config()  # a width the heads do not divide fails here, before any demos
        if not isinstance(self.recovery_demos, int) or self.recovery_demos < 0:
            raise ConfigError(
                "recovery_demos is the episodes per in-domain task of a DAgger round and must be "
                f"an integer >= 0 (0 = no round), got {self.recovery_demos!r}"
            )
        t = self.recovery_takeover
        if len(t) != 2 or not 0 <= t[0] <= t[1] < 1:
            raise ConfigError(
                f"recovery_takeover {self.recovery_takeover}: need 0 <= lo <= hi < 1 (the share "
                "of each episode the VLA drives before the expert), e.g. 0.1,0.6"
            )
        if not 0.0 <= self.pretrain_language_dropout < 1.0:
            raise ConfigError(
                "pretrain_language_dropout is the share of null instructions in pretraining and "
                f"must be in [0, 1), got {self.pretrain_language_dropout}"
            )
        if not 0.0 <= self.finetune_language_dropout < 1.0:
            raise ConfigError(
                "finetune_language_dropout is the share of null instructions in the VLA's "
                f"finetuning and must be in [0, 1), got {self.finetune_language_dropout}"
            )
        if not 0.0 < self.r2_language_dropout < 1.0:
            raise ConfigError(
                "r2_language_dropout is the share of null instructions in R2's finetuning and "
                f"must be in (0, 1), got {self.r2_language_dropout}"
            )

    def model_knobs(self) -> tuple[int, ...]:
        """The `MODEL_KNOBS` values, () when none is set (the preset's model)."""
        values = tuple(getattr(self, k) for k in MODEL_KNOBS)
        return values if any(values) else ()

    def model_config(self):
        """The first stage's model: the policies preset's, with the `MODEL_KNOBS` that are set."""
        overrides = [f"model.{k}={v}" for k in MODEL_KNOBS if (v := getattr(self, k))]
        return config_lib.apply_overrides(config_lib.get_preset(self.preset), overrides).model


# pretraining scenes away from LIBERO-Spatial's (CF-Spatial / CF-Focused are evaluated on a scene
# family only the in-domain finetuning has shown: the knob studies in docs/USAGE.md)
_HELD_OUT_PRETRAIN = ("libero_object/0", "libero_goal/0", "libero_10/0")

PRESETS = {
    # the GPU recipe: the paper's 50 demos per in-domain task, a d_model 128 x 4-layer model
    # reading 40 token ids (20 words), 8,000 finetuning steps, the bundled recipe's null shares
    # (15% of the VLA's finetuning instructions, 30% of R2's; see below). The steps were chosen
    # on validation seed 101 among 4,000 / 8,000 / 16,000 on expert revision 2's demos
    # (docs/results/recipe_choice_h100_2026-12-22): the recipe must reach >= 80% in-domain
    # success AND show the shortcut (CF-Spatial biased > faithful grounding) AND leave CAG a
    # language signal to amplify. 4,000: 81.0% in-domain, no shortcut (faithful 43 / biased 39%
    # grounding); 16,000: 91.7%, a strong shortcut (21 / 70%) that CAG hardly moves (the
    # instructed and null branches barely differ); 8,000: 90.0%, 33 / 59%, and CAG-TF at omega 2
    # +18.7 / -12.0 pp. ~2 min of training on one H100 for the L1 head (~4 min of demos first)
    "default": BundleConfig(
        data=demos.DataConfig(pretrain_layouts=_HELD_OUT_PRETRAIN),
        finetune_steps=8000,
        finetune_language_dropout=0.15,
        r2_language_dropout=0.3,
        d_model=128,
        num_layers=4,
        max_tokens=40,  # every registered instruction whole (24 ids cut two second targets)
    ),
    # CPU-sized, LIBERO-Spatial scenes only (CF-Spatial, CF-Focused): ~16 min on 2 cores
    "cpu": BundleConfig(
        preset="tiny",
        pretrain_steps=3000,
        finetune_steps=1500,
        lora_steps=500,
        lora_rank=4,
        data=demos.DataConfig(
            layout_suites=("libero_spatial",),
            pretrain_layouts=("libero_spatial/0",),
            pretrain_tasks=96,
            pretrain_demos_per_task=2,
            lin_demos=10,
            batch=96,
            episode_steps=70,
        ),
    ),
    # CPU-sized over every suite's scenes, tiny model (bundled until 2026-12-17; its knob studies):
    # ~38 min of demos + ~3 min of training on 2 cores. The knobs that make the vision
    # shortcut here (docs/USAGE.md, the knob studies): pretraining scenes that are not the
    # headline suite's (the paper's OXE-vs-LIBERO split: the randomized pretraining layouts reuse
    # the LIBERO-Object, -Goal and -10 bases' fixtures, never LIBERO-Spatial's, so CF-Spatial /
    # CF-Focused run on a scene family that only the in-domain finetuning has shown), and a short
    # finetune (1500 steps; at 4000 and 12000 steps this tiny all-suite policy, without null
    # instructions, follows the instruction more often than the layout's training task).
    "cpu_all": BundleConfig(
        preset="tiny",
        pretrain_steps=3000,
        finetune_steps=1500,
        lora_steps=500,
        lora_rank=4,
        data=demos.DataConfig(
            pretrain_layouts=_HELD_OUT_PRETRAIN,
            pretrain_tasks=96,
            pretrain_demos_per_task=2,
            lin_demos=10,
            batch=100,
            episode_steps=70,
            long_episode_steps=200,
        ),
    ),
    # CI-sized: every stage runs, nothing is meant to be good
    "tiny": BundleConfig(
        preset="tiny",
        pretrain_steps=60,
        finetune_steps=40,
        lora_steps=20,
        lora_rank=2,
        data=demos.DataConfig(
            layout_suites=("libero_spatial",),
            pretrain_layouts=("libero_spatial/0",),
            pretrain_tasks=8,
            pretrain_demos_per_task=1,
            lin_demos=1,
            batch=16,
            episode_steps=60,
        ),
    ),
}

# What is bundled: the cpu_all data and stages with the `default` model (d_model 64, 2 layers,
# batch 256) instead of the tiny one, and 15% null instructions in the VLA's finetuning. Chosen on
# validation seed 101 (docs/USAGE.md, the knob studies): at the tiny model size the shortcut was of
# the order of the run-to-run spread; at this size the VLA solves the in-domain tasks (100%), but
# without null instructions in finetuning only one of three training runs followed the layout's
# training task under a counterfactual instruction more often than the instruction; with them
# (`finetune_language_dropout=0.15`: the finetuning data also shows each layout with no usable
# instruction, so the scene alone is trained to predict the action) two of three do, and every
# pair (same seed and base) moves towards the training task; the third still follows the
# instruction, as does a retrain on an Intel CPU (its rollouts round differently: other demos).
# With 4000 finetuning steps two of three runs there show it in grounding and success and the
# third ties (docs/USAGE.md): the candidate for the next bundle. R2
# then takes a larger null share (0.3) so that it stays a variant of its own. ~70 min of training
# for both heads on 2 shared cores. The recipe bundled until 2026-12-18 is
# `--set finetune_language_dropout=0 r2_language_dropout=0.15`.
PRESETS["cpu_all_default"] = dataclasses.replace(
    PRESETS["cpu_all"], preset="default", finetune_language_dropout=0.15, r2_language_dropout=0.3
)


def _train(
    work: Path,
    name: str,
    data_dir: Path,
    cfg: BundleConfig,
    variant: str,
    steps: int,
    init: Path | None,
    head: str,
    extra=(),
):
    out = work / "runs" / name
    if (out / "DONE").exists():
        return out
    overrides = [f"train.steps={steps}", f"train.seed={cfg.train_seed}", f"model.head={head}"]
    overrides += extra
    want = cfg.model_config()
    if init is None:  # the first stage of a chain sets the model; later ones take the init's
        overrides += [f"model.{k}={getattr(want, k)}" for k in MODEL_KNOBS]
    else:
        overrides = [o for o in overrides if not o.startswith("model.head")]
    rc = training.make_run_config(cfg.preset, variant, overrides, init)
    if cfg.model_knobs() and init is not None:
        got = " ".join(f"{k}={getattr(rc.model, k)}" for k in MODEL_KNOBS)
        asked = " ".join(f"{k}={getattr(want, k)}" for k in MODEL_KNOBS)
        if got != asked:
            raise ConfigError(
                f"stage {name} starts from {init}, a {got} model, but the recipe asks for {asked}; "
                "train the first stage at that size (a new --work, or a knob point of its own)"
            )
    t0 = time.time()
    res = training.train(rc, data_dir, out, init=init, overwrite=True, progress=sys.stderr.isatty())
    (out / "DONE").write_text(
        json.dumps({"seconds": time.time() - t0, "step": int(getattr(res, "step", steps))})
    )
    return out


def _vla_variant(null_share: float) -> tuple[str, tuple[str, ...]]:
    """The training variant and overrides of a VLA stage with `null_share` of its instructions
    replaced by the null instruction (0: the plain VLA)."""
    if null_share > 0:
        return "vla_dropout", (f"train.language_dropout={null_share}",)
    return "vla", ()


def _train_pre(work: Path, name: str, data_dir: Path, cfg: BundleConfig, head: str) -> Path:
    """The pretraining stage: the VLA on the randomized corpus (with `pretrain_language_dropout`
    of its instructions replaced by the null instruction)."""
    variant, extra = _vla_variant(cfg.pretrain_language_dropout)
    return _train(work, name, data_dir, cfg, variant, cfg.pretrain_steps, None, head, extra)


def _train_vla(
    work: Path, name: str, data_dir: Path, cfg: BundleConfig, init: Path | None, head: str
) -> Path:
    """The VLA's finetuning stage (with `finetune_language_dropout` of its instructions nulled)."""
    variant, extra = _vla_variant(cfg.finetune_language_dropout)
    return _train(work, name, data_dir, cfg, variant, cfg.finetune_steps, init, head, extra)


WORK_CONFIG = "bundle_config.json"


# fields added after recipes were first recorded, left out of the record at these values so that
# older work dirs and knob-study run dirs still match their own runs
# (dotted paths into the recipe's dict)
_LATER_FIELDS = {
    "train_seed": 0,
    "finetune_language_dropout": 0.0,
    "r2_language_dropout": 0.15,
    "data.randomize.p_articulated": 0.0,
    "d_model": 0,
    "num_layers": 0,
    "max_tokens": 0,
    "recovery_demos": 0,
    "recovery_takeover": (0.1, 0.6),
}


def recipe(cfg: BundleConfig) -> dict:
    """``cfg`` as a dict, without the later fields (`_LATER_FIELDS`) at their defaults."""
    d = dataclasses.asdict(cfg)
    for path, default in _LATER_FIELDS.items():
        *parents, leaf = path.split(".")
        node = d
        for p in parents:
            node = node[p]
        if node[leaf] == default:  # tuples compare equal as tuples (asdict keeps them)
            del node[leaf]
    return d


def config_record(cfg: BundleConfig) -> dict:
    """``cfg`` as it reads back from JSON (tuples become lists): what is stored and compared."""
    return json.loads(json.dumps(recipe(cfg), default=str))


def check_work_dir(cfg: BundleConfig, work: Path) -> None:
    """Records the recipe in ``work`` on first use; raises ConfigError when ``work`` was made with
    a different one (its finished stages would be reused as if they were this recipe's).

    ``heads`` is not compared: each head's stages have their own run dirs.
    """
    current = config_record(cfg)
    current.pop("heads")
    path = work / WORK_CONFIG
    if not path.exists():
        path.write_text(json.dumps(current, indent=2))
        return
    stored = json.loads(path.read_text())
    diffs = sorted(k for k in stored.keys() | current.keys() if stored.get(k) != current.get(k))
    if diffs:
        raise ConfigError(
            f"work dir {work} was made with another recipe (differs in: {', '.join(diffs)}; "
            f"see {path}); its finished stages would be reused as this one's. Use a new --work, "
            f"or delete {work}/runs, {work}/export, {work}/data/pretrain, {work}/data/finetune "
            f"and {path} to retrain here (the demo groups in {work}/data/*.parts are cached by "
            "content and reused)"
        )


def _workers(argv_list: list[list[str]], jobs: int) -> None:
    """Runs `python -m mjx_cf.bundle ARGV` for each argv, `jobs` at a time, sharing the device."""
    env = {
        **os.environ,
        "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
        "XLA_PYTHON_CLIENT_MEM_FRACTION": f"{0.9 / jobs:.3f}",
    }

    def one(argv):
        r = subprocess.run(
            [sys.executable, "-m", "mjx_cf.bundle", *argv], env=env, capture_output=True, text=True
        )
        out = (r.stdout + r.stderr).splitlines()
        lines = [ln for ln in out if ln.startswith(("[bundle]", "  ", "error"))]
        if lines:
            print("\n".join(lines), flush=True)
        if r.returncode != 0:
            tail = "\n".join(out[-20:])
            raise RuntimeError(
                f"bundle worker {' '.join(argv)} failed (exit {r.returncode}):\n{tail}"
            )

    with ThreadPoolExecutor(jobs) as ex:
        list(ex.map(one, argv_list))


def run(
    cfg: BundleConfig,
    work: Path,
    export: bool = False,
    jobs: int = 1,
    worker_argv: tuple[str, list[str]] | None = None,
    export_dtype: str = EXPORT_DTYPE,
    lora_storage: str = LORA_STORAGE[0],
) -> dict[str, Path]:
    """Runs the whole recipe; returns the exported policy dirs by name.

    `jobs > 1` runs the demo groups and then the heads in parallel workers (`worker_argv` =
    (preset, --set overrides): the CLI arguments that rebuild `cfg` in a worker).
    """
    _check_install_options(export_dtype, lora_storage)  # before hours of work, not after
    work.mkdir(parents=True, exist_ok=True)
    check_work_dir(cfg, work)
    if jobs > 1 and worker_argv is None:
        raise ValueError("jobs > 1 needs worker_argv=(bundle preset, overrides) to rebuild cfg")
    preset, sets = worker_argv or ("", [])

    def argv(*more_sets):
        return ["--work", str(work), "--preset", preset, "--set", *sets, *more_sets]

    if jobs > 1:
        todo = [
            ["--group", f"{corpus}:{k}"]
            for corpus in ("pretrain", "finetune")
            if not (work / "data" / corpus).exists()
            for k in range(len(demos.corpus_tasks(cfg.data, corpus)))
        ]
        _workers([argv() + t for t in todo], jobs)
    data_dirs = {}
    for corpus in ("pretrain", "finetune"):
        d = work / "data" / corpus
        if not d.exists():
            t0 = time.time()
            _, summary = demos.build_corpus(
                cfg.data,
                corpus,
                d,
                verbose=sys.stderr.isatty(),
                cache_dir=work / "data" / f"{corpus}.parts",
                log=lambda m: print(m, flush=True),
            )
            print(
                f"[bundle] {corpus}: {summary['num_samples']} samples, {summary['episodes_kept']}/{summary['episodes_run']} episodes, {time.time() - t0:.0f} s",
                flush=True,
            )
        data_dirs[corpus] = d
    if jobs > 1 and len(cfg.heads) > 1:
        _workers([argv(f"heads={h}") for h in cfg.heads], min(jobs, len(cfg.heads)))
    exported = {}
    for head in cfg.heads:
        pre = _train_pre(work, f"pre_{head}", data_dirs["pretrain"], cfg, head)
        vla = _train_vla(work, f"vla_{head}", data_dirs["finetune"], cfg, pre, head)
        finetune = data_dirs["finetune"]
        if cfg.recovery_demos:  # one DAgger round: the finetuning stages again, on the aggregate
            finetune = _recovery_corpus(work, cfg, vla, finetune, head)
            vla = _train_vla(work, f"vla_r1_{head}", finetune, cfg, pre, head)
        va = _train(work, f"va_{head}", finetune, cfg, "va", cfg.finetune_steps, pre, head)
        r2 = _train(
            work,
            f"vla_dropout_{head}",
            finetune,
            cfg,
            "vla_dropout",
            cfg.finetune_steps,
            pre,
            head,
            (f"train.language_dropout={cfg.r2_language_dropout}",),
        )
        r4 = _train(
            work,
            f"va_lora_{head}",
            finetune,
            cfg,
            "va_lora",
            cfg.lora_steps,
            vla,
            head,
            (f"model.lora_rank={cfg.lora_rank}",),
        )
        for name, run_dir in (
            ("pre", pre),
            ("vla", vla),
            ("va", va),
            ("vla_dropout", r2),
            ("va_lora", r4),
        ):
            dst = work / "export" / f"{name}_{head}"
            # R4 is stored as its adapters over the VLA's export (what is installed)
            base = work / "export" / f"vla_{head}" if name == "va_lora" else None
            if not dst.exists() or (base is not None and not _is_adapter_export(dst)):
                ckpt.export_policy(run_dir, dst, lora_base=base, overwrite=True)
            exported[f"{name}_{head}"] = dst
        print(f"[bundle] head {head}: trained and exported", flush=True)
    if export:
        install(cfg, exported, dtype=export_dtype, lora_storage=lora_storage)
    return exported


def _recovery_corpus(work: Path, cfg: BundleConfig, vla: Path, base: Path, head: str) -> Path:
    """The DAgger round's corpus of one head: `base` plus recovery demos from `vla`'s states."""
    out = work / "data" / f"recovery_{head}"
    if not (out / "manifest.json").exists():
        t0 = time.time()
        data = dataclasses.replace(cfg.data, lin_demos=cfg.recovery_demos)
        _, summary = demos.build_recovery(
            data,
            vla,
            out,
            tuple(cfg.recovery_takeover),
            base,
            overwrite=True,
            log=lambda m: print(m, flush=True),
            cache_dir=work / "data" / f"recovery_{head}.parts",
        )
        print(
            f"[bundle] recovery_{head}: {summary['recovery_samples']} samples from "
            f"{summary['episodes_kept']}/{summary['episodes_run']} episodes added to the "
            f"finetuning corpus, {time.time() - t0:.0f} s",
            flush=True,
        )
    return out


def _is_adapter_export(path: Path) -> bool:
    return "lora_base" in ckpt.read_metadata(path)[2]


def _lora_base_name(name: str) -> str | None:
    """The installed VLA an R4 VA's adapters adapt (``va_lora_l1`` -> ``vla_l1``), else None."""
    return "vla_" + name.removeprefix("va_lora_") if name.startswith("va_lora_") else None


def _check_install_options(dtype: str, lora_storage: str) -> None:
    if dtype not in ckpt.STORED_DTYPES:
        raise ConfigError(f"export dtype must be one of {list(ckpt.STORED_DTYPES)}, got {dtype!r}")
    if lora_storage not in LORA_STORAGE:
        raise ConfigError(f"lora storage must be one of {list(LORA_STORAGE)}, got {lora_storage!r}")


def install(
    cfg: BundleConfig,
    exported: dict[str, Path],
    dest: Path = CHECKPOINT_DIR,
    dtype: str = EXPORT_DTYPE,
    lora_storage: str = LORA_STORAGE[0],
) -> None:
    """Writes the exported policies (but the pretrained bases) into ``dest`` with their weights
    stored in ``dtype``, and ``BUNDLE.json`` recording, per head, the recipe and the storage
    (`read_record`; heads installed before and not now keep their records).

    ``lora_storage="adapters"`` stores each R4 VA as its LoRA adapters over the installed VLA
    (``va_lora_l1`` over ``vla_l1``: a few percent of its size; it loads as that VLA's weights
    with the adapters merged); ``"merged"`` stores the merged weights like every other policy.
    """
    _check_install_options(dtype, lora_storage)
    installed = {name for name in exported if not name.startswith("pre_")}
    bases = {name: _lora_base_name(name) for name in installed}
    if lora_storage == "adapters":
        missing = sorted(f"{n} (over {b})" for n, b in bases.items() if b and b not in installed)
        if missing:
            raise ConfigError(
                f"R4 VAs {missing} are stored as adapters over a VLA that is not installed with "
                "them: install that VLA too, or pass lora_storage='merged'"
            )
    dest.mkdir(parents=True, exist_ok=True)
    # the pretrained base is not needed at evaluation time; the VLAs go before their adapters
    for name in sorted(installed, key=lambda n: bases[n] is not None):
        base = dest / bases[name] if bases[name] and lora_storage == "adapters" else None
        ckpt.export_policy(exported[name], dest / name, dtype=dtype, overwrite=True, lora_base=base)
    made = {
        "bundle_config": config_record(cfg),
        "export_dtype": dtype,
        "lora_storage": lora_storage,
        "device": str(jax.devices()[0].device_kind),
        "expert_revision": expert_lib.REVISION,  # of the demos the policies were trained on
    }
    made["bundle_config"].pop("heads")
    heads = {name.rsplit("_", 1)[1] for name in installed}  # vla_l1 -> l1
    # a head installed earlier (another call, machine or recipe) keeps its own record while its
    # policies are still there: the record says how each installed head was made
    kept = {
        h: r for h, r in read_record(dest).items() if h not in heads and any(dest.glob(f"*_{h}"))
    }
    record = {"heads": {**kept, **{h: made for h in sorted(heads)}}}
    (dest / BUNDLE_RECORD).write_text(json.dumps(record, indent=2, default=str))


BUNDLE_RECORD = "BUNDLE.json"


def read_record(dest: Path = CHECKPOINT_DIR) -> dict[str, dict]:
    """How each installed head was made: {head: {bundle_config (without heads), export_dtype,
    lora_storage, device, expert_revision}}; {} when ``dest`` has no record.

    Reads the one-recipe record that installs wrote before 2026-12-22 too (every head of its
    ``bundle_config.heads`` made by that recipe)."""
    path = Path(dest) / BUNDLE_RECORD
    if not path.exists():
        return {}
    meta = json.loads(path.read_text())
    if "heads" in meta:
        return meta["heads"]
    config = {k: v for k, v in meta["bundle_config"].items() if k != "heads"}
    flat = {**meta, "bundle_config": config}
    return {h: flat for h in meta["bundle_config"]["heads"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_cf.bundle", description=__doc__.split("\n")[0])
    ap.add_argument("--work", required=True, help="work dir (data, runs, export)")
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="BundleConfig overrides, e.g. data.lin_demos=20",
    )
    ap.add_argument(
        "--export", action="store_true", help="copy the results into mjx_cf/checkpoints"
    )
    ap.add_argument(
        "--export-dtype",
        default=EXPORT_DTYPE,
        choices=ckpt.STORED_DTYPES,
        help="dtype the package's copies store their weights in (default float16: half the size; "
        "they load as float32, the runs and <work>/export keep float32)",
    )
    ap.add_argument(
        "--lora-storage",
        default=LORA_STORAGE[0],
        choices=LORA_STORAGE,
        help="how the package stores the R4 VAs (default adapters: only their LoRA adapters, "
        "loaded over the installed VLA; merged: full merged weights)",
    )
    ap.add_argument("--jobs", type=int, default=1, help="parallel worker processes (GPU hosts: 4)")
    ap.add_argument("--group", default=None, help=argparse.SUPPRESS)  # worker: CORPUS:K demos only
    args = ap.parse_args(argv)
    if args.jobs < 1:
        print(f"error: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    from mjx_cf.policies.config import apply_overrides

    try:
        cfg = apply_overrides(PRESETS[args.preset], args.set)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.group is not None:
        corpus, _, k = args.group.partition(":")
        parts = Path(args.work) / "data" / f"{corpus}.parts"
        demos.cache_group(cfg.data, corpus, int(k), parts, log=print)
        return 0
    worker_argv = (args.preset, list(args.set))
    t0 = time.time()
    try:
        out = run(
            cfg,
            Path(args.work),
            args.export,
            args.jobs,
            worker_argv,
            args.export_dtype,
            args.lora_storage,
        )
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        print(
            f"[bundle] finished stages are kept in {args.work}: rerun to continue", file=sys.stderr
        )
        return 1
    print(
        f"[bundle] done in {time.time() - t0:.0f} s on {jax.devices()[0].device_kind}: {', '.join(sorted(out))}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
