"""Generate demonstration corpora: ``python -m mjx_cf.data {pretrain,finetune,recovery} --out DIR [--set k=v ...]``.

Examples::

    python -m mjx_cf.data pretrain --out data/pretrain --set pretrain_tasks=512
    python -m mjx_cf.data finetune --out data/finetune --set lin_demos=50 lout_demos=0
    python -m mjx_cf.data recovery --policy runs/vla --base data/finetune --out data/round1 \
        --takeover 0.1:0.6 --set layout_suites=libero_10 lin_demos=20

``recovery``: the policy acts for the first 10-60% of each episode, then the scripted expert
finishes from wherever it left the scene (one round of DAgger; ``lin_demos`` episodes per task of
``layout_suites``); with ``--base``, the output is that corpus with these demos appended.

A thin CLI over ``mjx_cf.data.demos``; prints what it generated, where, on which device.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from mjx_cf.data import demos
from mjx_cf.policies.checkpoint import CheckpointError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_cf.data", description=__doc__.split("\n")[0])
    ap.add_argument("corpus", choices=("pretrain", "finetune", "recovery"))
    ap.add_argument("--out", required=True, help="dataset directory to create")
    ap.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="DataConfig overrides"
    )
    ap.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    ap.add_argument("--policy", help="recovery: the checkpoint that drives each episode's start")
    ap.add_argument(
        "--takeover", default="0.1:0.6", help="recovery: LO:HI fractions of the episode (0.1:0.6)"
    )
    ap.add_argument("--base", help="recovery: a corpus to append the recovery demos to")
    args = ap.parse_args(argv)
    if args.corpus == "recovery" and not args.policy:
        ap.error("recovery needs --policy CHECKPOINT (e.g. the finetuned VLA's run dir)")
    if args.corpus != "recovery" and (args.policy or args.base):
        ap.error(f"--policy and --base are recovery options, not {args.corpus}'s")
    try:
        cfg = demos.apply_overrides(demos.DataConfig(), args.set)
        t0 = time.time()
        if args.corpus == "recovery":
            if Path(args.out).exists() and not args.overwrite:  # before minutes of rollouts
                raise FileExistsError(f"{args.out} exists; pass --overwrite to replace it")
            path, summary = demos.build_recovery(
                cfg, args.policy, args.out, demos.parse_takeover(args.takeover), args.base,
                overwrite=args.overwrite, verbose=True, log=print,
            )  # fmt: skip
        else:
            path, summary = demos.build_corpus(
                cfg, args.corpus, args.out, overwrite=args.overwrite, verbose=True, log=print
            )
    except (ValueError, KeyError, FileExistsError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {path}: {summary['num_samples']} samples from {summary['episodes_kept']}/"
        f"{summary['episodes_run']} successful expert episodes in {time.time() - t0:.1f} s on {summary['device']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
