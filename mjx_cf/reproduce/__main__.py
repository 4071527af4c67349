"""``python -m mjx_cf.reproduce --preset quick --out DIR``: the paper's findings, side by side.

A thin CLI over ``reproduce.pipeline.reproduce``. Exit codes: 0 the report is written; 2 bad
input (one message, nothing written); 3 stopped at ``--max-minutes`` with chunks left
(continue with ``--resume``).
"""

from __future__ import annotations

import argparse
import sys

from mjx_cf.evaluate.sweep import PolicyLoadError
from mjx_cf.metrics import io as metrics_io
from mjx_cf.reproduce import claims
from mjx_cf.reproduce.execute import ReproduceError
from mjx_cf.reproduce.pipeline import reproduce
from mjx_cf.reproduce.presets import PRESETS, PresetError
from mjx_cf.sweep_args import SweepArgError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m mjx_cf.reproduce",
        description="Reproduce the paper's tables and figures with mjx_cf; writes "
        "REPRODUCTION.md (our numbers beside the paper's, a verdict per claim).",
    )
    p.add_argument("--preset", default="quick", help=f"one of {', '.join(PRESETS)} (default quick)")
    p.add_argument("--out", default="runs/reproduce", help="output directory")
    p.add_argument(
        "--checkpoints",
        default=None,
        help="checkpoint directory laid out like mjx_cf/checkpoints (default: the bundled ones)",
    )
    p.add_argument("--resume", action="store_true", help="continue the reproduction in --out")
    p.add_argument("--overwrite", action="store_true", help="replace what --out holds")
    p.add_argument(
        "--impl",
        default="jax",
        help="physics: jax (default) or warp (MuJoCo Warp, one GPU; pip install -e '.[warp]')",
    )
    p.add_argument(
        "--heads",
        default=None,
        help="run only these policy heads, comma separated: l1, flow (default: the preset's)",
    )
    p.add_argument(
        "--flow-mode",
        default="final",
        help="how CAG mixes the flow head's branches: final (the final action chunks, as the "
        "original code; default) or velocity (the velocity at every integration step)",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="stop between chunks before this many minutes (continue with --resume)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.max_minutes is not None and args.max_minutes <= 1:
        print(f"error: --max-minutes {args.max_minutes} must be > 1.", file=sys.stderr)
        return 2
    from tqdm.auto import tqdm

    bar = None

    def progress(n, dt):  # the bar appears with the first chunk (after every input check)
        nonlocal bar
        if bar is None:
            bar = tqdm(unit="trial", desc="trials")
        bar.update(n)
        bar.set_postfix(trials_per_s=f"{n / max(dt, 1e-9):.2f}")

    try:
        outcome = reproduce(
            args.preset,
            args.out,
            checkpoints=args.checkpoints,
            resume=args.resume,
            overwrite=args.overwrite,
            max_seconds=None if args.max_minutes is None else 60 * args.max_minutes,
            command=metrics_io.command_line("mjx_cf.reproduce", argv),
            log=lambda s: tqdm.write(s),
            progress=progress,
            impl=args.impl,
            flow_mode=args.flow_mode,
            heads=args.heads,
        )
    except (PresetError, PolicyLoadError, SweepArgError, ReproduceError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    if not outcome.complete:
        print(
            f"stopped at the time budget: {outcome.chunks_done}/{outcome.chunks_total} chunks "
            f"done ({outcome.wall_s:.0f} s). Continue with: python -m mjx_cf.reproduce "
            f"--preset {args.preset} --out {args.out} --resume"
            + (f" --max-minutes {args.max_minutes:g}" if args.max_minutes else "")
        )
        return 3
    w = outcome.written
    t = claims.tally(w.verdicts)
    print(
        "\n".join(f"{v.verdict:>14s}  {v.claim_id:7s} [{v.head}] {v.statement}" for v in w.verdicts)
    )
    print(f"\n{claims.tally_text(t)}; {outcome.wall_s:.0f} s; report: {w.markdown}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
