"""Make the bundled checkpoints: ``python -m mjx_cf.bundle --work DIR [--preset default] [--export]``.

The recipe (the paper's, at toy scale), each stage a library call:

1. demos: the pretraining corpus (randomized layouts, language decides) and the finetuning corpus
   (LIBERO layouts with their in-domain tasks only, `lout_demos` per counterfactual task);
2. per head (l1, flow): ``pre`` = VLA pretrained on the randomized corpus; then from ``pre``
   ``vla`` (finetuned VLA, language on), ``va`` (R5: same finetune, language dropped),
   ``vla_dropout`` (R2: finetune with random language dropout), and from ``vla``
   ``va_lora`` (R4: LoRA adapters on the VLA with language dropped, merged);
3. export each (EMA weights + config only) to ``<work>/export/<name>_<head>`` and, with
   ``--export``, into the package (``mjx_cf/checkpoints``).

Every stage is skipped when its output exists (re-running continues a killed pipeline).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import jax

from mjx_cf.data import demos
from mjx_cf.evaluate.sweep import CHECKPOINT_DIR
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies import training


@dataclasses.dataclass(frozen=True)
class BundleConfig:
    """Steps of each stage (model/optimiser sizes come from the policies preset)."""

    preset: str = "default"
    pretrain_steps: int = 6000
    finetune_steps: int = 3000
    lora_steps: int = 1500
    lora_rank: int = 8
    heads: tuple[str, ...] = ("l1", "flow")
    data: demos.DataConfig = demos.DataConfig()


PRESETS = {
    "default": BundleConfig(),
    # CPU-sized (the checkpoints bundled when no GPU was available): minutes on 2 cores
    "cpu": BundleConfig(
        preset="tiny",
        pretrain_steps=3000,
        finetune_steps=1500,
        lora_steps=500,
        lora_rank=4,
        data=demos.DataConfig(pretrain_tasks=96, pretrain_demos_per_task=2, lin_demos=10, batch=96, episode_steps=70),
    ),
    # CI-sized: every stage runs, nothing is meant to be good
    "tiny": BundleConfig(
        preset="tiny",
        pretrain_steps=60,
        finetune_steps=40,
        lora_steps=20,
        lora_rank=2,
        data=demos.DataConfig(pretrain_tasks=8, pretrain_demos_per_task=1, lin_demos=1, batch=16, episode_steps=60),
    ),
}


def _train(work: Path, name: str, data_dir: Path, cfg: BundleConfig, variant: str, steps: int, init: Path | None, head: str, extra=()):
    out = work / "runs" / name
    if (out / "DONE").exists():
        return out
    overrides = [f"train.steps={steps}", f"model.head={head}", *extra]
    if init is not None:
        overrides = [o for o in overrides if not o.startswith("model.head")]
    rc = training.make_run_config(cfg.preset, variant, overrides, init)
    t0 = time.time()
    res = training.train(rc, data_dir, out, init=init, overwrite=True, progress=sys.stderr.isatty())
    (out / "DONE").write_text(json.dumps({"seconds": time.time() - t0, "step": int(getattr(res, "step", steps))}))
    return out


def run(cfg: BundleConfig, work: Path, export: bool = False) -> dict[str, Path]:
    """Runs the whole recipe; returns the exported policy dirs by name."""
    work.mkdir(parents=True, exist_ok=True)
    data_dirs = {}
    for corpus in ("pretrain", "finetune"):
        d = work / "data" / corpus
        if not d.exists():
            t0 = time.time()
            _, summary = demos.build_corpus(cfg.data, corpus, d, verbose=sys.stderr.isatty())
            print(f"[bundle] {corpus}: {summary['num_samples']} samples, {summary['episodes_kept']}/{summary['episodes_run']} episodes, {time.time() - t0:.0f} s", flush=True)
        data_dirs[corpus] = d
    exported = {}
    for head in cfg.heads:
        pre = _train(work, f"pre_{head}", data_dirs["pretrain"], cfg, "vla", cfg.pretrain_steps, None, head)
        vla = _train(work, f"vla_{head}", data_dirs["finetune"], cfg, "vla", cfg.finetune_steps, pre, head)
        va = _train(work, f"va_{head}", data_dirs["finetune"], cfg, "va", cfg.finetune_steps, pre, head)
        r2 = _train(work, f"vla_dropout_{head}", data_dirs["finetune"], cfg, "vla_dropout", cfg.finetune_steps, pre, head)
        r4 = _train(work, f"va_lora_{head}", data_dirs["finetune"], cfg, "va_lora", cfg.lora_steps, vla, head, (f"model.lora_rank={cfg.lora_rank}",))
        for name, run_dir in (("pre", pre), ("vla", vla), ("va", va), ("vla_dropout", r2), ("va_lora", r4)):
            dst = work / "export" / f"{name}_{head}"
            if not dst.exists():
                ckpt.export_policy(run_dir, dst)
            exported[f"{name}_{head}"] = dst
        print(f"[bundle] head {head}: trained and exported", flush=True)
    if export:
        CHECKPOINT_DIR.mkdir(parents=True, exist_ok=True)
        for name, src in exported.items():
            if name.startswith("pre_"):
                continue  # the pretrained base is not needed at evaluation time
            dst = CHECKPOINT_DIR / name
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst)
        meta = {"bundle_config": dataclasses.asdict(cfg), "device": str(jax.devices()[0].device_kind)}
        (CHECKPOINT_DIR / "BUNDLE.json").write_text(json.dumps(meta, indent=2, default=str))
    return exported


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_cf.bundle", description=__doc__.split("\n")[0])
    ap.add_argument("--work", required=True, help="work dir (data, runs, export)")
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="BundleConfig overrides, e.g. data.lin_demos=20")
    ap.add_argument("--export", action="store_true", help="copy the results into mjx_cf/checkpoints")
    args = ap.parse_args(argv)
    from mjx_cf.policies.config import ConfigError, apply_overrides

    try:
        cfg = apply_overrides(PRESETS[args.preset], args.set)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    out = run(cfg, Path(args.work), export=args.export)
    print(f"[bundle] done in {time.time() - t0:.0f} s on {jax.devices()[0].device_kind}: {', '.join(sorted(out))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
