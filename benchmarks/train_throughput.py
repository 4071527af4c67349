"""Training steps/s and examples/s of the policies' jitted train step, per preset, head and variant.

    python -m benchmarks.train_throughput                                   # CPU: tiny, default
    python -m benchmarks.train_throughput --presets tiny,default,large --steps 200 --json out.json

Times the step `mjx_cf.policies.training.train` runs (`jitted_train_step`: batch sampling on
device, loss, AdamW + clipping, EMA, buffer donation) on a device-resident corpus: the synthetic
toy corpus of `policies.dataset` by default (`--samples` rows; the step's cost does not depend on
what the rows hold), or a real demo corpus with `--data DIR` (a `mjx_cf.data` output). Compile
time (first call) is reported apart; checkpointing and logging, which `train` does every few
hundred steps, are not in the timed loop. Prints a table and writes JSON with machine, versions
and the exact command.
"""

from __future__ import annotations

import argparse
import time

import jax
from flax import nnx

from benchmarks._common import Report, parse_names, print_table
from mjx_cf.policies import dataset as dataset_lib
from mjx_cf.policies import model as model_lib
from mjx_cf.policies import training


def corpus(data: str | None, samples: int, horizon: int) -> dataset_lib.Dataset:
    if data:
        return dataset_lib.load_dataset(data)
    arrays, manifest = dataset_lib.make_synthetic_dataset(0, samples, horizon=horizon)
    return dataset_lib.Dataset(arrays=arrays, manifest=manifest)


def bench(preset: str, head: str, variant: str, ds: dataset_lib.Dataset, steps: int) -> dict:
    config = training.resolve_run_config(
        training.make_run_config(preset, variant, [f"model.head={head}"])
    )
    root = jax.random.key(0)
    graphdef, params = nnx.split(model_lib.make_model(config.model, root))
    state = training.init_train_state(config, params, root)
    data = training.device_data(ds, config.model)
    step_fn = training.jitted_train_step(graphdef, config)
    key = jax.random.key(1)
    t0 = time.perf_counter()
    state, metrics = step_fn(state, data, key)
    jax.block_until_ready(metrics)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        state, metrics = step_fn(state, data, key)
    jax.block_until_ready((state, metrics))
    dt = time.perf_counter() - t0
    batch = config.train.batch_size
    return {
        "preset": preset,
        "head": head,
        "variant": variant,
        "params": model_lib.num_params(params),
        "batch_size": batch,
        "steps": steps,
        "compile_s": compile_s,
        "seconds": dt,
        "steps_per_s": steps / dt,
        "examples_per_s": steps * batch / dt,
        "final_loss": float(metrics["loss"]),
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="tiny,default", help="policies presets, comma list")
    p.add_argument("--heads", default="l1,flow")
    p.add_argument(
        "--variants", default="vla,va", help="vla, vla_dropout, va (va_lora needs --init)"
    )
    p.add_argument("--steps", type=int, default=100, help="timed steps per row")
    p.add_argument("--samples", type=int, default=20_000, help="rows of the synthetic corpus")
    p.add_argument(
        "--data", default=None, help="a demo corpus directory instead of the synthetic one"
    )
    p.add_argument("--json", default=None)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.steps < 1 or args.samples < 1:
        raise SystemExit("error: --steps and --samples must be >= 1")
    if "va_lora" in parse_names(args.variants):
        raise SystemExit(
            "error: va_lora trains adapters on a VLA checkpoint; time vla or va instead"
        )
    horizon = max(training.make_run_config(p).model.horizon for p in parse_names(args.presets))
    ds = corpus(args.data, args.samples, horizon)
    report = Report(
        "train_throughput", "benchmarks.train_throughput", argv, args.json,
        {**vars(args), "num_samples": ds.num_samples},
    )  # fmt: skip
    for preset in parse_names(args.presets):
        for head in parse_names(args.heads):
            for variant in parse_names(args.variants):
                row = bench(preset, head, variant, ds, args.steps)
                report.append("rows", row)
                print(
                    f"[train_throughput] {preset}/{head}/{variant}: {row['steps_per_s']:,.1f} "
                    f"steps/s (compile {row['compile_s']:.1f} s)",
                    flush=True,
                )
    report.save(complete=True)
    cols = ("preset", "head", "variant", "params", "batch", "steps/s", "examples/s", "compile s")
    rows = [
        (r["preset"], r["head"], r["variant"], r["params"], r["batch_size"], r["steps_per_s"],
         r["examples_per_s"], r["compile_s"])
        for r in report["rows"]
    ]  # fmt: skip
    print_table(f"train step throughput on {report['device']} ({report['date']})", cols, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
