"""Generate demonstration corpora: ``python -m mjx_cf.data {pretrain,finetune} --out DIR [--set k=v ...]``.

Examples::

    python -m mjx_cf.data pretrain --out data/pretrain --set pretrain_tasks=512
    python -m mjx_cf.data finetune --out data/finetune --set lin_demos=50 lout_demos=0

A thin CLI over ``mjx_cf.data.demos``; prints what it generated, where, on which device.
"""

from __future__ import annotations

import argparse
import sys
import time

from mjx_cf.data import demos


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_cf.data", description=__doc__.split("\n")[0])
    ap.add_argument("corpus", choices=("pretrain", "finetune"))
    ap.add_argument("--out", required=True, help="dataset directory to create")
    ap.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="DataConfig overrides"
    )
    ap.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    args = ap.parse_args(argv)
    try:
        cfg = demos.apply_overrides(demos.DataConfig(), args.set)
        t0 = time.time()
        path, summary = demos.build_corpus(
            cfg, args.corpus, args.out, overwrite=args.overwrite, verbose=True, log=print
        )
    except (ValueError, KeyError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {path}: {summary['num_samples']} samples from {summary['episodes_kept']}/"
        f"{summary['episodes_run']} successful expert episodes in {time.time() - t0:.1f} s on {summary['device']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
