"""The benchmarks feed the bundled policies what they read, and run end to end at a tiny size.

The GPU run of 2026-12-23 found `cag_step` and `omega_sweep` handing the bundled policies
(``max_tokens = 40``) the trial batch's default 24-id instructions: a shape error at trace time.
The default test checks the instructions each benchmark builds; the `slow` ones run both
benchmarks' `main` on a few trials (an MJX compile each) and read their JSON back.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import cag_step, omega_sweep
from mjx_cf.evaluate.runner import make_trials
from mjx_cf.evaluate.sweep import policies_for
from mjx_cf.policies.tokenizer import tokenize_batch
from mjx_cf.scenes.registry import get_suite


def test_cag_step_builds_the_instructions_at_the_policies_token_length():
    tasks = get_suite("libero_cf_spatial")[:2]
    (batch,) = make_trials(tasks, 1, [1.0])
    vla, _ = policies_for("l1", "none", None, None)
    assert batch.tokens.shape[1] != vla.config.max_tokens  # else the check below is vacuous
    policies, tokens = cag_step.build_policies(batch, ["l1"], ["env", "vla", "cag_va"], "final")
    assert [p[0] for p in policies] == ["env", "vla", "cag_va"]
    expected = tokenize_batch(batch.instructions, vla.config.vocab_size, vla.config.max_tokens)
    np.testing.assert_array_equal(tokens, expected)


def test_a_benchmark_records_the_environment_settings_that_change_its_numbers(monkeypatch):
    """A GPU row measured under XLA_FLAGS=--xla_gpu_autotune_level=0 (2026-12-23) had the same
    command line as the default: the JSON must say which settings it ran under."""
    from benchmarks import _common

    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_autotune_level=0")
    monkeypatch.setenv("MJX_CF_COMPILE_AHEAD", "0")
    monkeypatch.setenv("SOMETHING_ELSE", "1")
    env = _common.machine()["environment"]
    assert env["XLA_FLAGS"] == "--xla_gpu_autotune_level=0"
    assert env["MJX_CF_COMPILE_AHEAD"] == "0" and "SOMETHING_ELSE" not in env


@pytest.mark.slow
def test_cag_step_runs_end_to_end(tmp_path):
    out = tmp_path / "cag_step.json"
    argv = ["--batches", "2", "--heads", "l1", "--variants", "env,vla,cag_va", "--steps", "4",
            "--repeats", "1", "--policy-reps", "1", "--json", str(out)]  # fmt: skip
    assert cag_step.main(argv) == 0
    report = json.loads(out.read_text())
    assert report["complete"]
    variants = report["batches"][0]["variants"]
    assert set(variants) == {"env/-", "vla/l1", "cag_va/l1"}
    assert report["batches"][0]["recompiled_at_call"] == 0  # one program for every branch


@pytest.mark.slow
def test_omega_sweep_vmap_equals_loop_end_to_end(tmp_path):
    out = tmp_path / "omega_sweep.json"
    argv = ["--tasks", "2", "--trials", "1", "--omega", "1,2", "--max-steps", "6",
            "--modes", "vmap,loop", "--json", str(out)]  # fmt: skip
    assert omega_sweep.main(argv) == 0
    modes = json.loads(out.read_text())["modes"]
    assert modes["loop"]["agreement_with_vmap"]["identical_trials"] == 1.0


def test_the_plot_draws_the_chosen_cag_step_variants_per_device():
    from benchmarks import plot

    row = {"control_steps_per_s": 1.0}
    doc = {
        "benchmark": "cag_step",
        "device": "gpu:NVIDIA H100 80GB HBM3",
        "batches": [
            {
                "batch": b,
                "peak_bytes": 2**20 * b,
                "variants": {"env/-": row, "vla/l1": row, "cag_tf/l1": row},
            }
            for b in (256, 1024)
        ],
    }
    thr, mem = plot._series(doc, {"env", "vla"})
    assert sorted(thr) == [
        "env (cag_step) (NVIDIA H100 80GB HBM3)",
        "vla/l1 (NVIDIA H100 80GB HBM3)",
    ]
    assert thr["vla/l1 (NVIDIA H100 80GB HBM3)"] == [(256, 1.0), (1024, 1.0)]
    assert mem == {"peak (NVIDIA H100 80GB HBM3)": [(256, 256.0), (1024, 1024.0)]}
    assert len(plot._series(doc)[0]) == 3  # None: every variant
