"""When each chunk of a reproduce (or sweep) run was written, from the chunk files' times: one row
per chunk in the order written, then the gaps of 10 s or more (compiles, restarts) and the
chunks' running time per sweep and head.

    python tools/chunk_timeline.py RUN_DIR [> timeline.txt]

RUN_DIR is a reproduce --out (sweeps/*/chunks/) or a sweep --out (chunks/). Chunk files carry
no timing: the times are their mtimes (a tarball keeps them to 1 s), so a row's "since previous"
is the chunk's run time plus whatever ran between (a compile, a restart).
"""

import json
import os
import sys
from pathlib import Path


def rows(run: Path) -> list[tuple]:
    out = []
    for f in sorted(run.glob("sweeps/*/chunks/chunk_*.json")) + sorted(
        run.glob("chunks/chunk_*.json")
    ):
        d = json.loads(f.read_text())
        r = d["records"]
        sweep = f.parent.parent.name if f.parent.parent != run else "-"
        out.append((
            os.path.getmtime(f), sweep, d["chunk"], len(r),
            ",".join(sorted({x["suite"] for x in r})), ",".join(sorted({x["head"] for x in r})),
            ",".join(sorted({x["guidance"] for x in r})), ",".join(sorted({x.get("split", "-") for x in r})),
        ))  # fmt: skip
    return sorted(out)


def main(run: str) -> None:
    table = rows(Path(run))
    if not table:
        raise SystemExit(f"no chunk files under {run} (sweeps/*/chunks/ or chunks/)")
    t0 = table[0][0]
    print(
        "# since first (s), since previous (s), sweep, chunk, trials, suites, head, guidance, split"
    )
    prev, gaps, per = t0, [], {}
    for t, sweep, chunk, n, suites, head, guidance, split in table:
        print(
            f"{t - t0:6.0f} {t - prev:5.0f}  {sweep} {chunk} {n} {suites} {head} {guidance} {split}"
        )
        if t - prev >= 10:
            gaps.append(t - prev)
        else:
            agg = per.setdefault((sweep, head), [0, 0, 0.0])
            agg[0], agg[1], agg[2] = agg[0] + 1, agg[1] + n, agg[2] + (t - prev)
        prev = t
    span = table[-1][0] - t0
    print(f"# {len(table)} chunks, {sum(r[3] for r in table)} trials, {span:.0f} s from the first file "
          f"to the last; {len(gaps)} gaps of >= 10 s: {sum(gaps):.0f} s")  # fmt: skip
    for (sweep, head), (k, n, s) in sorted(per.items()):
        print(f"# {sweep} {head}: {k} chunks after a gap < 10 s, {n} trials, {s:.0f} s, "
              f"{s / max(k, 1):.1f} s a chunk")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])
