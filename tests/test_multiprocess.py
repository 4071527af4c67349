"""`python -m mjx_cf.sweep` as a 2-process run (`jax.distributed`, gloo collectives between CPU
processes, 2 host devices each) gives, trial for trial, what one process gives; only process 0
writes `--out`.

Each process is given its own `--out` (as on hosts without a shared file system), so the one that
must stay unwritten shows whether process 1 wrote anything. Every chunk of 4 trials spans the 4
devices of both processes, one trial each: a process that returned only its own devices' trials,
or the wrong ones, would give other records. The check binds: the trials touch their targets at
different steps and places (asserted).

Three compiles (two processes and the reference) make this `slow` (`pytest -m slow`); that an
error found by one process stops all of them, before anything compiles, is quick.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_cf import sweep, sweep_args

REPO = Path(__file__).resolve().parent.parent
ARGS = [
    "--suite", "libero_spatial", "--trials", "1", "--guidance", "none", "--omega", "1",
    "--max-steps", "32", "--wait-steps", "2", "--chunk-size", "4", "--seed", "3",
]  # fmt: skip
NUM_PROCESSES = 2
DEVICES_PER_PROCESS = 2
TIMEOUT_S = 900
EXACT = (
    "first_touched",
    "first_touch_step",
    "faithful_grounding",
    "biased_grounding",
    "faithful_success",
    "biased_success",
    "faithful_success_step",
    "biased_success_step",
    "invalid",
)
# grasp positions to 0.1 mm, as tests/test_evaluator.py: per-device batch shapes differ between the
# runs, and XLA's vectorization of float32 sums differs with them
GRASP_ATOL = 1e-4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker_env() -> dict[str, str]:
    env = dict(os.environ)
    # tests/conftest.py forces 8 devices for this process; each worker gets its own count
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "host_platform_device_count" not in f]
    flags.append(f"--xla_force_host_platform_device_count={DEVICES_PER_PROCESS}")
    env["XLA_FLAGS"] = " ".join(flags)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    return env


def _start_workers(argvs: list[list[str]], cwd: Path) -> list[subprocess.Popen]:
    """One `python -m mjx_cf.sweep` per argv (process i gets argvs[i]), all of one run."""
    coordinator = f"127.0.0.1:{_free_port()}"
    procs = []
    for i, argv in enumerate(argvs):
        distributed = ["--coordinator", coordinator, "--num-processes", str(len(argvs))]
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "mjx_cf.sweep", *argv, *distributed, "--process-id", str(i)],
                cwd=cwd,
                env=_worker_env(),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    return procs


def _wait(procs: list[subprocess.Popen]) -> list[tuple[int, str, str]]:
    results = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=TIMEOUT_S)
            results.append((p.returncode, out, err))
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        results = [(-9, *p.communicate()) for p in procs]
        pytest.fail(f"the workers ran past {TIMEOUT_S} s\n{_describe(results)}")
    return results


def _describe(results) -> str:
    return "\n".join(
        f"--- process {i}: exit {rc}\nstdout (tail):\n{out[-2000:]}\nstderr (tail):\n{err[-6000:]}"
        for i, (rc, out, err) in enumerate(results)
    )


def _by_trial(run_dir: Path) -> dict[tuple, dict]:
    records = sweep_args.ChunkStore(run_dir).read_records()
    return {(r["guidance"], r["task_index"], r["seed"], r["omega"]): r for r in records}


@pytest.mark.slow
def test_two_process_sweep_equals_one_process(tmp_path):
    out_dirs = [tmp_path / f"process_{i}" for i in range(NUM_PROCESSES)]
    procs = _start_workers([[*ARGS, "--out", str(out)] for out in out_dirs], tmp_path)
    try:  # the single-process reference compiles and runs while the workers do
        reference = tmp_path / "single"
        assert sweep.main([*ARGS, "--out", str(reference)]) == 0
    finally:
        results = _wait(procs)
    assert all(rc == 0 for rc, _, _ in results), f"a worker failed\n{_describe(results)}"
    assert not out_dirs[1].exists(), "process 1 wrote --out; only process 0 may"
    for name in ("run.json", "results.json", "trials.csv", "report.md"):
        assert (out_dirs[0] / name).is_file(), f"process 0 did not write {name}"
    assert "in 2 processes" in results[0][1]  # the report names the 4 devices of 2 processes

    multi, single = _by_trial(out_dirs[0]), _by_trial(reference)
    assert sorted(multi) == sorted(single) and len(single) == 10
    touched = [k for k in single if single[k]["first_touched"] >= 0]
    assert len({single[k]["first_touch_step"] for k in touched}) > 1, (
        "too few distinct touches for the comparison to bind: lengthen --max-steps"
    )
    for k in sorted(single):
        a, b = multi[k], single[k]
        for f in EXACT:
            assert a[f] == b[f], f"{f} of trial {k}: 2 processes {a[f]!r}, 1 process {b[f]!r}"
        np.testing.assert_allclose(
            np.asarray(a["grasp_pos"], float),
            np.asarray(b["grasp_pos"], float),
            rtol=0,
            atol=GRASP_ATOL,
            err_msg=f"grasp_pos of trial {k}",
        )


def test_an_error_in_one_process_stops_every_process(tmp_path):
    # process 1 alone is given a bad omega: both stop before anything is compiled or written
    out_dirs = [tmp_path / f"process_{i}" for i in range(NUM_PROCESSES)]
    omegas = ["1", "3:1"]  # the last --omega counts
    argvs = [
        [*ARGS, "--omega", w, "--out", str(out)] for w, out in zip(omegas, out_dirs, strict=True)
    ]
    results = _wait(_start_workers(argvs, tmp_path))
    assert [rc for rc, _, _ in results] == [2, 2], _describe(results)
    assert "error: another process stopped" in results[0][2], _describe(results)
    assert "error: omega range '3:1' is inverted" in results[1][2], _describe(results)
    assert not any(out.exists() for out in out_dirs)
