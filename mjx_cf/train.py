"""Train a policy: ``python -m mjx_cf.train --data DIR --out RUN_DIR [options]``.

Examples::

    python -m mjx_cf.train --data demos/ --out runs/vla --preset default
    python -m mjx_cf.train --data demos/ --out runs/va --variant va
    python -m mjx_cf.train --data demos/ --out runs/va_lora --variant va_lora --init runs/vla \\
        --set model.lora_rank=8 train.steps=5000
    python -m mjx_cf.train --data demos/ --out runs/vla --resume

A thin CLI over ``mjx_cf.policies.training.train``.
"""

from __future__ import annotations

import argparse
import sys

from mjx_cf.policies import checkpoint, config, training


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mjx_cf.train", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset dir (manifest.json + arrays.npz)")
    p.add_argument("--out", required=True, help="run dir (checkpoints, metrics.jsonl, config.json)")
    p.add_argument("--preset", choices=config.PRESETS, help="config preset (default: default)")
    p.add_argument("--variant", choices=config.VARIANTS, help="overrides train.variant")
    p.add_argument("--init", help="checkpoint to start from (required by va_lora)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="e.g. train.steps=500")
    p.add_argument(
        "--until-step", type=int, help="stop (and checkpoint) at this step; --resume continues"
    )
    p.add_argument("--no-progress", action="store_true", help="disable the progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.resume and (args.set or args.variant or args.init or args.preset):
        print(
            "error: --resume continues the run with its stored config; drop --preset/--variant/"
            "--init/--set (start a new run to change them)",
            file=sys.stderr,
        )
        return 2
    try:
        run_config = None  # on --resume: the run's own config
        if not args.resume:
            preset = args.preset or "default"
            run_config = training.make_run_config(preset, args.variant, args.set, args.init)
        result = training.train(
            run_config,
            args.data,
            args.out,
            init=args.init,
            resume=args.resume,
            overwrite=args.overwrite,
            until_step=args.until_step,
            progress=not args.no_progress,
        )
    except (config.ConfigError, checkpoint.CheckpointError, training.dataset_lib.DatasetError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"trained {result.config.train.variant} to step {int(result.state.step)}: {result.run_dir}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
