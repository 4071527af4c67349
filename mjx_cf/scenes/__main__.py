"""``python -m mjx_cf.scenes``: inspect the LIBERO-CF task registry.

Commands:
    list [SUITE ...]  every suite (or those named) with its tasks: instruction, faithful and biased
                   conditions, layout, scene changes and max steps.
    markdown       the task documentation (the contents of docs/TASKS.md).
    check [SUITE ...] [--trials N] [--impl jax|warp]  run the scripted expert batched on every task;
                   touch parity with C MuJoCo.

An unknown suite prints one line with the closest names and exits with code 2.
"""

from __future__ import annotations

import argparse
import sys

from mjx_cf.scenes import registry


def format_suite(suite: str) -> str:
    """Human-readable listing of one suite (canonical name or alias)."""
    tasks = registry.get_suite(suite)
    name = registry.resolve_suite(suite)
    lines = [f"{name}: {len(tasks)} tasks, max {tasks[0].max_steps} steps"]
    for t in tasks:
        lines.append(f"  [{t.index:2d}] {t.instruction}    ({t.layout}, max {t.max_steps} steps)")
        lines.append(f"       faithful: {' & '.join(map(str, t.faithful)) or '-'}")
        lines.append(f"       biased:   {' & '.join(map(str, t.biased)) or '-'}")
        for x in t.removed_objects:
            lines.append(f"       removed:  {x}")
        for inst, cat, where in t.added_objects:
            lines.append(f"       added:    {inst} ({cat}) at {where}")
    return "\n".join(lines)


def _list(suites: list[str]) -> int:
    print("\n\n".join(format_suite(s) for s in suites))
    return 0


def _check(suites: list[str], trials: int, impl: str) -> int:
    from mjx_cf.evaluate.check import check_tasks  # heavy (jax, mujoco): only for `check`

    if impl == "warp":
        from mjx_cf.env.warp_backend import WarpUnavailableError, require_warp, share_gpu_memory

        share_gpu_memory()  # before anything starts JAX's backend
        try:
            require_warp()
        except WarpUnavailableError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    tasks = tuple(t for s in suites for t in registry.get_suite(s))
    return int(check_tasks(tasks, trials=trials, impl=impl))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_cf.scenes", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for cmd in ("list", "check"):
        p = sub.add_parser(cmd)
        p.add_argument("suite", nargs="*", help="suite names or aliases (default: all)")
        if cmd == "check":
            p.add_argument(
                "--trials", type=int, default=8, help="seeded trials per task (default 8)"
            )
            p.add_argument(
                "--impl",
                choices=("jax", "warp"),
                default="jax",
                help="the env's physics: MJX's JAX backend (default) or MuJoCo Warp (needs warp-lang)",
            )
    sub.add_parser("markdown")
    args = ap.parse_args(argv)
    if args.cmd == "markdown":
        print(registry.render_tasks_markdown(), end="")
        return 0
    try:
        suites = [registry.resolve_suite(s) for s in args.suite] or list(registry.SUITES)
    except registry.UnknownSuiteError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return _list(suites) if args.cmd == "list" else _check(suites, args.trials, args.impl)


if __name__ == "__main__":
    raise SystemExit(main())
