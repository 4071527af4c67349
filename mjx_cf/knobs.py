"""``python -m mjx_cf.knobs --point data.lin_demos=50 --point pretrain_steps=0``: which data and
training knobs make (or remove) the vision shortcut.

Each point is the bundle preset (``--preset``, default ``cpu``: LIBERO-Spatial scenes) with some
`BundleConfig` overrides; the first point is the preset itself. For every point the recipe's VLA and
VA (R5) are trained (l1 head) — demos cached per group and shared by every point, the pretrained
base shared by the points with the same pretraining corpus, steps and null share,
``pretrain_steps=0`` = no pretraining — and then evaluated on the same trials (same seeds, same
initial states) without guidance and with CAG-VA at each ``--omega`` (``--guidance none``: without
guidance only, and no VA is trained). Policies are traced
parameters, so one compiled program per (bucket, guidance program) serves every point.

Writes ``OUT/knobs.json`` (every rate with its Wilson interval, per point) and ``OUT/knobs.md``;
finished trainings and evaluated points are kept, so a rerun continues a killed study.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax

from mjx_cf import bundle
from mjx_cf.data import demos
from mjx_cf.evaluate import sweep as sweep_lib
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.metrics import io as metrics_io
from mjx_cf.metrics import tables
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies.config import ConfigError, apply_overrides
from mjx_cf.scenes.registry import ALIASES, get_suite, list_suites

HEAD = "l1"
DEFAULT_SUITES = ("libero_cf_spatial", "libero_cf_spatial_focused", "libero_spatial")
GUIDANCE = ("none", "va")  # what a point is evaluated with (``--guidance``)
METRICS = ("faithful_grounding", "biased_grounding", "faithful_success", "biased_success")


@dataclasses.dataclass(frozen=True)
class Point:
    """One setting of the study: the preset with `overrides` applied."""

    overrides: tuple[str, ...]
    cfg: bundle.BundleConfig

    @property
    def label(self) -> str:
        return " ".join(self.overrides) or "preset"

    @property
    def record(self) -> dict:
        """The resolved config as stored in knobs.json (JSON types: tuples become lists)."""
        return bundle.config_record(self.cfg)

    @property
    def slug(self) -> str:
        """Run-directory key: the resolved config, so a changed preset never reuses old runs."""
        return _hash(bundle.recipe(self.cfg))


def _hash(obj) -> str:
    return hashlib.sha256(repr(obj).encode()).hexdigest()[:12]


def make_points(preset: str, point_args: Sequence[str], grid_args: Sequence[str]) -> list[Point]:
    """The preset first, then each ``--point`` (space-separated overrides), then the cartesian
    product of the ``--grid KEY=V1,V2`` items. Raises ConfigError on an unknown key or bad value."""
    sets: list[tuple[str, ...]] = [()]
    sets += [tuple(p.split()) for p in point_args]
    if grid_args:
        axes = []
        for item in grid_args:
            key, sep, values = item.partition("=")
            if not sep or not values:
                raise ConfigError(
                    f"--grid item {item!r} is not KEY=V1,V2 (e.g. data.lin_demos=10,50)"
                )
            axes.append([f"{key}={v}" for v in values.split(",")])
        sets += [tuple(c) for c in itertools.product(*axes)]
    base = dataclasses.replace(bundle.PRESETS[preset], heads=(HEAD,))
    out, seen = [], set()
    for s in sets:
        if s in seen:
            continue
        seen.add(s)
        cfg = apply_overrides(base, list(s))
        if cfg.pretrain_steps < 0 or cfg.finetune_steps < 1:
            raise ConfigError(
                f"point {' '.join(s)!r}: need pretrain_steps >= 0 (0 = no pretraining) and "
                f"finetune_steps >= 1; got {cfg.pretrain_steps}, {cfg.finetune_steps}"
            )
        out.append(Point(s, cfg))
    return out


def _corpus(out: Path, data: demos.DataConfig, which: str, log) -> Path:
    """The corpus directory of `data` (built once per distinct corpus; groups cached)."""
    d = out / "data" / f"{which}-{demos.corpus_tag(data, which)}"
    if not d.exists():
        t0 = time.time()
        _, summary = demos.build_corpus(
            data, which, d, cache_dir=out / "cache" / f"{which}.parts", log=log
        )
        log(
            f"[knobs] {which} corpus {d.name}: {summary['num_samples']} samples, "
            f"{summary['episodes_kept']}/{summary['episodes_run']} episodes, {time.time() - t0:.0f} s"
        )
    return d


def train_point(out: Path, point: Point, log=print, va: bool = True) -> dict[str, Path]:
    """Trains (or finds) the point's VLA and (with `va`) VA; returns their exported checkpoints."""
    cfg = point.cfg
    finetune = _corpus(out, cfg.data, "finetune", log)
    pre = None
    if cfg.pretrain_steps > 0:
        pretrain = _corpus(out, cfg.data, "pretrain", log)
        key = (pretrain.name, cfg.preset, cfg.pretrain_steps, cfg.pretrain_language_dropout)
        key += (cfg.train_seed,) if cfg.train_seed else ()  # (left out at 0: older tags hold)
        key += cfg.model_knobs()  # (d_model, num_layers, max_tokens) when any is set
        tag = _hash(key)
        pre = bundle._train_pre(out, f"pre-{tag}", pretrain, cfg, HEAD)
    # the VA never reads an instruction: points that differ only in the VLA's finetuning null
    # share train one VA
    va_slug = _hash(bundle.recipe(dataclasses.replace(cfg, finetune_language_dropout=0.0)))
    runs = {"vla": bundle._train_vla(out, f"vla-{point.slug}", finetune, cfg, pre, HEAD)}
    if va:
        runs["va"] = bundle._train(
            out, f"va-{va_slug}", finetune, cfg, "va", cfg.finetune_steps, pre, HEAD
        )
    paths = {}
    for variant, run in runs.items():
        dst = out / "export" / run.name
        if not dst.exists():
            ckpt.export_policy(run, dst)
        paths[variant] = dst
    log(f"[knobs] trained {point.label}")
    return paths


def _policy_paths(paths: dict[str, Path]) -> tuple[str, str | None]:
    """(VLA, VA or None) checkpoint paths of a point, as the sweep takes them."""
    return str(paths["vla"]), (str(paths["va"]) if "va" in paths else None)


class Study:
    """The evaluation of a study: one plan of trials, compiled once, run with each point's policies."""

    def __init__(
        self,
        suites: Sequence[str],
        trials: int,
        omegas: Sequence[float],
        seed: int,
        rollout_cfg: Callable[[int], RolloutConfig],
        paths: dict[str, Path],
        guidance: Sequence[str] = GUIDANCE,
    ):
        total = sum(len(get_suite(s)) for s in suites) * trials * max(1, len(omegas))
        self.units = sweep_lib.plan(
            suites, (HEAD,), tuple(guidance), omegas, trials, total, *_policy_paths(paths)
        )
        self.chunk_size = total  # one chunk per unit
        self.seed = seed
        self.rollout_cfg = rollout_cfg
        self._evaluators: dict = {}  # shared by every point: same batches, traced parameters
        self.compile_seconds = 0.0

    def run(self, paths: dict[str, Path]) -> tuple[list[dict], float]:
        """Per-trial records of one point's policies, and the seconds the trials took."""
        units = []
        for u in self.units:
            cond, uncond = sweep_lib.policies_for(HEAD, u.guidance, *_policy_paths(paths))
            units.append(dataclasses.replace(u, cond=cond, uncond=uncond))
        recs: list[dict] = []
        stats = sweep_lib.run(
            units, set(range(sum(u.num_chunks for u in units))), lambda c, r: recs.extend(r),
            self.chunk_size, self.seed, self.rollout_cfg, evaluators=self._evaluators,
        )  # fmt: skip
        self.compile_seconds += stats["compile_seconds"]
        return recs, stats["seconds"]


def summarize(point: Point, recs: list[dict]) -> list[dict]:
    """Rates of one point per (guidance, omega, suite), with the point's label and overrides."""
    return [
        {"point": point.label, "overrides": list(point.overrides), **row}
        for row in tables.summarize(recs)
    ]


def _rate(cell: dict) -> float:
    """A rate cell of `tables.summarize`: {rate, ...}, or the subgoal counts {reached, atoms}."""
    return cell["reached"] / cell["atoms"] if "atoms" in cell else cell["rate"]


def markdown(rows: Sequence[dict], header: str) -> str:
    """One table row per (point, guidance, omega): every suite's rates, in %."""
    suites = tables.order_suites({r["suite"] for r in rows})
    cols = []
    for s in suites:
        lab = tables.suite_label(s)
        if tables.is_cf_suite(s):
            cols += [(s, m, f"{lab} {m.replace('_', ' ')}") for m in METRICS]
        else:
            cols.append((s, "faithful_success", f"{lab} success"))
            if any("faithful_subgoals" in r for r in rows if r["suite"] == s):
                cols.append((s, "faithful_subgoals", f"{lab} subgoals reached"))
    keys = []
    for r in rows:
        k = (r["point"], r["guidance"], r["omega"])
        if k not in keys:
            keys.append(k)
    by = {(r["point"], r["guidance"], r["omega"], r["suite"]): r for r in rows}
    lines = [
        header,
        "",
        "| Point | Guidance | ω | trials | " + " | ".join(c[2] for c in cols) + " |",
        "|---" * (4 + len(cols)) + "|",
    ]
    for point, guidance, omega in keys:
        cells = []
        for s, m, _ in cols:
            r = by.get((point, guidance, omega, s))
            cells.append("" if r is None or m not in r else f"{100 * _rate(r[m]):.0f}")
        # valid trials per suite, in column order (invalid trials are left out of every rate)
        n = " / ".join(
            str(by[point, guidance, omega, s]["n"])
            for s in suites
            if (point, guidance, omega, s) in by
        )
        om = "-" if guidance == "none" else f"{omega:g}"
        lines.append(f"| {point} | {guidance} | {om} | {n} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "*Cells: rate in % (Wilson intervals in knobs.json); trials: valid trials per suite, in "
        "column order. Faithful = the instructed task, biased = the layout's training task; a "
        "vision shortcut is biased > faithful on the CF suites. Subgoals reached: atoms of the "
        "multi-step goals that held at once, over all their atoms.*",
    ]
    return "\n".join(lines) + "\n"


def task_markdown(trials: dict[str, list[dict]]) -> str:
    """Per task: each point's no-guidance trials (`trials`: point label -> its records), as
    "faithful successes / trials", with "· a/b atoms" (the subgoals reached) on multi-step goals
    and "· b biased" (the layout's training task) on the CF suites. Empty when no point has
    no-guidance trials."""
    by: dict[tuple[str, str], dict[str, list[dict]]] = {}
    for label, recs in trials.items():
        for r in recs:
            if r["guidance"] == "none":
                by.setdefault((r["suite"], r["task"]), {}).setdefault(label, []).append(r)
    if not by:
        return ""
    labels = [lab for lab in trials if any(lab in v for v in by.values())]
    lines = [
        "## Per task (no guidance)",
        "",
        "| Suite | Task | " + " | ".join(f"P{i}" for i in range(len(labels))) + " |",
        "|---" * (2 + len(labels)) + "|",
    ]

    def first(key):  # a record of the task (its instruction and index)
        return next(iter(by[key].values()))[0]

    for suite in tables.order_suites({s for s, _ in by}):
        keys = sorted((k for k in by if k[0] == suite), key=lambda k: first(k)["task_index"])
        for key in keys:
            cells = []
            for lab in labels:
                recs = by[key].get(lab, [])
                if not recs:
                    cells.append("")
                    continue
                cell = f"{sum(r['faithful_success'] for r in recs)}/{len(recs)}"
                if recs[0].get("num_subgoals", 0) >= 2:
                    reached = sum(r["faithful_subgoals"] for r in recs)
                    cell += f" · {reached}/{sum(r['num_subgoals'] for r in recs)} atoms"
                if tables.is_cf_suite(suite):
                    cell += f" · {sum(r['biased_success'] for r in recs)} biased"
                cells.append(cell)
            name = first(key).get("instruction", key[1])
            lines.append(f"| {tables.suite_label(suite)} | {name} | " + " | ".join(cells) + " |")
    lines += ["", *(f"- P{i}: {lab}" for i, lab in enumerate(labels))]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m mjx_cf.knobs", description=__doc__.split("\n\n")[0].replace("``", "")
    )
    p.add_argument("--out", required=True, help="study directory (kept; a rerun continues)")
    p.add_argument("--preset", default="cpu", choices=sorted(bundle.PRESETS), help="bundle preset")
    p.add_argument(
        "--point",
        action="append",
        default=[],
        metavar="'KEY=V [KEY=V ...]'",
        help="a point: BundleConfig overrides (repeatable), e.g. 'data.lin_demos=50 finetune_steps=3000'",
    )
    p.add_argument(
        "--grid", nargs="*", default=[], metavar="KEY=V1,V2", help="cartesian product of values"
    )
    p.add_argument("--suite", nargs="+", default=list(DEFAULT_SUITES), help="evaluation suites")
    p.add_argument("--trials", type=int, default=4, help="trials per task (default 4)")
    p.add_argument("--omega", default="2", help="CAG-VA guidance scales, comma list (default 2)")
    p.add_argument(
        "--guidance",
        nargs="+",
        default=list(GUIDANCE),
        choices=GUIDANCE,
        help="what each point is evaluated with (default: none va); 'none' alone trains no VA",
    )
    p.add_argument("--seed", type=int, default=7, help="evaluation seed (default 7)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on every task's horizon")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        points = make_points(args.preset, args.point, args.grid)
        omegas = [float(v) for v in args.omega.split(",") if v]
        args.suite = [ALIASES.get(s, s) for s in args.suite]
        unknown = [s for s in args.suite if s not in list_suites()]
        if unknown:
            raise ConfigError(f"unknown suite(s) {unknown}; choose from {list_suites()}")
        if args.trials < 1 or not omegas:
            raise ConfigError("need --trials >= 1 and at least one --omega value")
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    summary_path = out / "knobs.json"
    previous = metrics_io.read_json(summary_path) if summary_path.exists() else {}
    eval_cfg = {
        "suites": args.suite, "trials": args.trials, "omega": omegas, "seed": args.seed,
        "max_steps": args.max_steps, "preset": args.preset,
    }  # fmt: skip
    guidance = [g for g in GUIDANCE if g in args.guidance]
    if guidance != list(GUIDANCE):  # recorded only when not the default (older studies match)
        eval_cfg["guidance"] = guidance
    done = previous.get("points", {}) if previous.get("evaluation") == eval_cfg else {}

    def rcfg(max_steps: int) -> RolloutConfig:
        cap = max_steps if args.max_steps is None else min(max_steps, args.max_steps)
        return RolloutConfig(max_steps=cap)

    study = None
    results = dict(done)
    for point in points:
        paths = train_point(out, point, va="va" in guidance)
        if results.get(point.label, {}).get("bundle_config") == point.record:
            continue
        study = study or Study(args.suite, args.trials, omegas, args.seed, rcfg, paths, guidance)
        recs, seconds = study.run(paths)
        # every trial of the point (which tasks fail, where the first touch went)
        trials = metrics_io.write_trials_csv(out / "trials" / f"{point.slug}.csv", recs)
        results[point.label] = {
            "overrides": list(point.overrides),
            "bundle_config": point.record,
            "checkpoints": {k: str(v) for k, v in paths.items()},
            "trials": str(trials.relative_to(out)),
            "eval_seconds": seconds,
            "rates": summarize(point, recs),
        }
        metrics_io.write_json(
            summary_path,
            {
                "evaluation": eval_cfg,
                "command": metrics_io.command_line("mjx_cf.knobs", argv),
                "device": metrics_io.describe_device(),
                "points": results,
            },
        )
        print(f"[knobs] evaluated {point.label} ({seconds:.0f} s)", flush=True)
    rows = [r for p in points for r in results[p.label]["rates"]]
    device = jax.devices()[0]
    header = (
        f"# Knob study ({args.preset} preset, {args.trials} trials/task, seed {args.seed}, "
        f"{device.platform}:{device.device_kind})"
    )
    text = markdown(rows, header)
    trials = {  # every point's kept trials (points evaluated before trials were kept have none)
        p.label: metrics_io.read_trials_csv(out / results[p.label]["trials"])
        for p in points
        if "trials" in results[p.label]
    }
    if per_task := task_markdown(trials):
        text += "\n" + per_task
    metrics_io.atomic_write_text(out / "knobs.md", text)
    print(text)
    print(
        f"[knobs] {len(points)} points in {time.time() - t_start:.0f} s "
        f"({study.compile_seconds if study else 0:.0f} s compiling); {out / 'knobs.md'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
