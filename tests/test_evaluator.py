"""The evaluator's batching contracts, with the bundled checkpoints on two CF-Spatial tasks:

- a vmapped omega sweep gives, trial for trial, what a loop over omega gives, from one compile;
- trials sharded over 8 (forced host CPU) devices give what one device gives (with the
  early-exit loop, whose stopping test is reduced across the devices);
- the early-exit loop gives every metric of the full scan, at fewer steps when the chunk's
  trials all stop early;
- omega actually reaches the policy (different omegas give different rollouts), so the two
  checks above compare something that can differ;
- tasks of one bucket with different horizons share the program, each trial counting only up to
  its own horizon (task 0 is given an 8-step horizon here, task 1 keeps LIBERO's 220);
- the single-branch variants share one guided apply that feeds the VLA each variant's inputs;
- a rollout with a per-step record (``tools/trace_trial.py``) is the evaluator's trial.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_cf.env.env import Env
from mjx_cf.evaluate.rollout import NOOP, RolloutConfig, make_rollout
from mjx_cf.evaluate.runner import Evaluator, make_trials, trial_rng
from mjx_cf.evaluate.sweep import Unit, guided_apply_for, policies_for
from mjx_cf.scenes.registry import get_suite

OMEGAS = (0.0, 1.0, 2.5)
SHORT = 8
CFG = RolloutConfig(max_steps=60, wait_steps=2, replan=4)
FIELDS = (
    "first_touched",
    "first_touch_step",
    "grasp_pos",
    "touched",
    "faithful_grounding",
    "biased_grounding",
)


class CountingApply:
    """The guided policy, counting how often JAX traces it."""

    def __init__(self, fn):
        self.fn, self.traces = fn, 0

    def __call__(self, *args, **kwargs):
        self.traces += 1
        return self.fn(*args, **kwargs)


@pytest.fixture(scope="module")
def setup():
    t0, t1 = get_suite("libero_cf_spatial")[:2]
    tasks = [dataclasses.replace(t0, max_steps=SHORT), t1]
    (batch,) = make_trials(tasks, trials=2, omegas=OMEGAS)
    cond, uncond = policies_for("l1", "va", None, None)
    # the instructions at the bundled VLA's token length, as the sweep gives them
    batch = dataclasses.replace(batch, tokens=batch.tokens_for(cond.config))
    unit = Unit("l1", "va", batch, cond, uncond, 0, 1)
    apply, params = guided_apply_for(unit, "final", "constant")
    return batch, CountingApply(apply), params


@pytest.fixture(scope="module")
def single(setup):
    batch, apply, params = setup
    ev = Evaluator(batch, CFG, apply, seed=3, num_devices=1)
    n = len(batch.task_index)
    swept = ev.run_chunk(params, np.arange(n), n)
    traces_after_sweep = apply.traces
    looped = {w: ev.run_chunk(params, np.arange(n), n, omega=np.full(n, w)) for w in OMEGAS}
    return ev, swept, looped, traces_after_sweep, apply.traces


def _rows(metrics, rows):
    return {f: np.asarray(getattr(metrics, f))[rows] for f in FIELDS}


def test_vmapped_omega_sweep_equals_loop_over_omega_with_one_compile(setup, single):
    batch, _, _ = setup
    _, swept, looped, traces_sweep, traces_total = single
    assert traces_sweep >= 1 and traces_total == traces_sweep  # the loop reused the sweep's program
    for w in OMEGAS:
        rows = np.flatnonzero(batch.omega == w)
        a, b = _rows(swept, rows), _rows(looped[w], rows)
        for f in FIELDS:
            np.testing.assert_array_equal(a[f], b[f], err_msg=f"{f} at omega={w}")


def test_omega_reaches_the_policy(setup, single):
    batch, _, _ = setup
    _, swept, _, _, _ = single
    assert (np.asarray(swept.first_touched) >= 0).any(), (
        "no trial touched anything: horizon too short"
    )
    by_w = [_rows(swept, np.flatnonzero(batch.omega == w)) for w in OMEGAS]
    differs = [
        not np.array_equal(by_w[0][f], by_w[-1][f], equal_nan=True)
        for f in ("first_touch_step", "grasp_pos")
    ]
    assert any(differs), "omega=0 and omega=2.5 gave identical rollouts"


def test_sharded_over_eight_devices_equals_one_device(setup, single):
    batch, apply, params = setup
    assert jax.device_count() == 8, "tests/conftest.py forces 8 host devices"
    ev1, swept, _, _, _ = single
    ev4 = Evaluator(batch, CFG, apply, seed=3, early_exit=True)
    assert ev4.num_devices == 8
    n = len(batch.task_index)
    sel = np.arange(n - 1)  # 11 trials: the chunk is padded to 16 = a multiple of the mesh
    m4 = ev4.run_chunk(params, sel, n - 1)
    a, b = _rows(m4, sel), _rows(swept, sel)
    # Per-device batch shapes differ (2 vs 12 trials) and XLA's vectorization of float32 sums
    # differs with them (seen: 9e-6 m), which contact-rich rollouts amplify. So: the first touch
    # (which object, at which step) exactly and grasp positions to 0.1 mm on every trial; the
    # episode-long latches (every object touched, faithful/biased grounding) exactly on all but
    # one trial (seen: a late marginal brush of one object flipping in 1 of 11). A sharding bug
    # (trials or seeds misaligned across devices) changes first touches on most trials.
    for f in ("first_touched", "first_touch_step"):
        np.testing.assert_array_equal(a[f], b[f], err_msg=f)
    np.testing.assert_allclose(a["grasp_pos"], b["grasp_pos"], rtol=0, atol=1e-4)
    latches = [f for f in FIELDS if f not in ("first_touched", "first_touch_step", "grasp_pos")]
    differs = np.zeros(len(sel), bool)
    for f in latches:
        differs |= (a[f] != b[f]).reshape(len(sel), -1).any(axis=1)
    assert differs.sum() <= 1, f"latched outcomes differ on trials {np.flatnonzero(differs)}"


def test_early_exit_loop_gives_the_full_scans_metrics_in_fewer_steps(setup, single):
    """The sweep's loop stops once no trial of the chunk is active (done, or past its own
    horizon). A done trial's metrics are frozen, so every metric must equal the full scan's; a
    chunk of the 8-step task's trials alone must stop after its wait + 8 steps, a chunk with the
    220-step task must run the whole 60-step cap."""
    batch, apply, params = setup
    _, swept, _, _, _ = single
    ev = Evaluator(batch, CFG, apply, seed=3, num_devices=1, early_exit=True)
    n = len(batch.task_index)
    full, ran = ev.run_chunk(params, np.arange(n), n, with_steps=True)
    short = np.flatnonzero(batch.task_index == 0)
    part, ran_short = ev.run_chunk(params, short, n, with_steps=True)  # padded: same program
    assert ran == CFG.wait_steps + CFG.max_steps
    assert ran_short == CFG.wait_steps + SHORT
    for f in dataclasses.fields(swept):
        want = np.asarray(getattr(swept, f.name))
        np.testing.assert_array_equal(np.asarray(getattr(full, f.name)), want, err_msg=f.name)
        np.testing.assert_array_equal(
            np.asarray(getattr(part, f.name)), want[short], err_msg=f"{f.name} (short chunk)"
        )


@pytest.fixture(scope="module")
def reseeded(setup, single):
    """The fixture's evaluator run again at its own seed (3) and at seed 4, given as inputs;
    and whether that traced the policy again."""
    batch, apply, params = setup
    ev = single[0]
    n = len(batch.task_index)
    before = apply.traces
    again = ev.run_chunk(params, np.arange(n), n, seed=3)
    other = ev.run_chunk(params, np.arange(n), n, seed=4)
    return again, other, apply.traces - before


def test_the_base_seed_is_an_input_one_program_for_every_seed(setup, single, reseeded):
    """Another base seed reuses the traced program and moves the trials' rng (the sweep's
    ProgramCache keeps one evaluator per program across seeds); the unbatched rollout with
    that seed's rng is the same trial (test_a_recorded_rollout_is_the_evaluators_trial)."""
    batch, _, params = setup
    ev, swept, _, _, _ = single
    again, other, retraces = reseeded
    assert retraces == 0, "a new seed value retraced the evaluator"
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(again, f), getattr(swept, f), err_msg=f)
    assert any(
        not np.array_equal(getattr(other, f), getattr(swept, f), equal_nan=True)
        for f in ("first_touch_step", "grasp_pos")
    ), "seeds 3 and 4 gave identical rollouts"
    n = len(batch.task_index)
    for bad in (-1, 2**32, 1.5, True):
        with pytest.raises(ValueError, match=r"base seed must be an integer in \[0, 2\*\*32\)"):
            ev.run_chunk(params, np.arange(n), n, seed=bad)


def test_run_chunk_rejects_misshaped_omega(single):
    ev = single[0]
    with pytest.raises(ValueError, match="one per trial"):
        ev.run_chunk(None, np.arange(2), 2, omega=np.zeros(3))


def test_each_trial_stops_counting_at_its_own_horizon(setup, single):
    batch, _, _ = setup
    _, swept, _, _, _ = single
    assert batch.max_steps == 220 and list(batch.horizons) == [SHORT, 220]  # one batch, one compile
    step = np.asarray(swept.first_touch_step)
    short, long = batch.task_index == 0, batch.task_index == 1
    last = CFG.wait_steps + SHORT  # env steps count the no-op wait too
    assert (step[short] <= last).all()  # -1 (none) or a touch within the horizon
    assert (step[long] > last).any(), "no touch after the short horizon: the check would not bind"


def test_trials_are_tokenized_at_the_policys_length():
    from mjx_cf.evaluate.sweep import truncated_instructions
    from mjx_cf.policies.config import ModelConfig
    from mjx_cf.policies.tokenizer import tokenize_batch

    tasks = [t for t in get_suite("libero_cf_long") if "front compartment" in t.instruction]
    (batch,) = make_trials(tasks, 1, [1.0])
    assert batch.tokens_for(ModelConfig()) is batch.tokens  # the default length: as stored
    wide = batch.tokens_for(ModelConfig(max_tokens=40))
    assert np.array_equal(wide, tokenize_batch(list(batch.instructions), max_tokens=40))
    assert np.array_equal(wide[:, :24], batch.tokens)

    @dataclasses.dataclass
    class Policy:  # what truncated_instructions reads of a loaded policy
        name: str
        config: ModelConfig

    def unit(width):
        return Unit("l1", "none", batch, Policy("vla", ModelConfig(max_tokens=width)), None, 0, 1)

    (line,) = truncated_instructions([unit(24), unit(24)])  # once per instruction and length
    assert "without 'mug to right of caddy'" in line and "model.max_tokens=24" in line
    assert truncated_instructions([unit(40)]) == []


def test_single_branch_units_share_one_apply_and_feed_the_vla_their_inputs(setup):
    """The sweep's single-branch units (none / vision_only / language_only) run one program: the
    VLA with the variant's modality mask in its params. Each must give the VLA that variant's
    inputs (the null instruction, or the objects' features zeroed); the policy alone, no physics."""
    import jax.numpy as jnp

    from mjx_cf.evaluate.sweep import program_of
    from mjx_cf.guidance import MODALITIES, blind_observation
    from mjx_cf.policies import model as model_lib
    from mjx_cf.scenes.compile import NUM_FEATURES, NUM_TOKENS

    batch, _, _ = setup
    vla, _ = policies_for("l1", "none", None, None)
    n = 4
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    obs = {
        "proprio": jax.random.uniform(k1, (n, 7), minval=-0.5, maxval=0.5),
        "objects": 0.1 * jax.random.normal(k2, (n, NUM_TOKENS, NUM_FEATURES)),
        "object_mask": jnp.ones((n, NUM_TOKENS), bool).at[:, -2:].set(False),
    }
    per_task = jnp.asarray(batch.tokens_for(vla.config))  # one row per task of the batch
    tokens = per_task[jnp.arange(n) % per_task.shape[0]]
    rng, progress, touched = jax.random.PRNGKey(1), jnp.zeros(n), jnp.zeros(n, bool)
    seen = {
        "none": (obs, tokens),
        "vision_only": (obs, jnp.zeros_like(tokens)),
        "language_only": (blind_observation(obs), tokens),
    }
    program, got = None, {}
    for variant in MODALITIES:
        apply, params = guided_apply_for(
            Unit("l1", variant, batch, vla, None, 0, 1), "final", "constant"
        )
        assert program_of(variant) == "single_branch"
        program = program or jax.jit(apply)  # the first unit's function runs every variant
        got[variant] = program(params, obs, tokens, rng, jnp.float32(2.0), progress, touched)
        want = jnp.clip(model_lib.apply_chunk(vla.graphdef, vla.params, *seen[variant], rng), -1, 1)
        np.testing.assert_allclose(got[variant], want, atol=1e-5, rtol=0)
    # the variants' inputs change the chunk, so the check above compares something that differs
    for variant in ("vision_only", "language_only"):
        assert float(jnp.abs(got[variant] - got["none"]).max()) > 1e-3


def test_the_schedules_parameters_reach_the_two_branch_program(setup):
    """The sweep's two-branch program takes the schedule's omega_start and direction as traced
    params (--omega-start, --schedule-reverse were once dropped on the way): with
    after_first_contact, reversed, a trial not yet touched is guided at omega and a touched one
    runs the conditional policy (omega 1); not reversed, the other way round; one trace serves
    both directions. The policy alone, no physics."""
    import jax.numpy as jnp

    from mjx_cf.guidance import ScheduleParams
    from mjx_cf.scenes.compile import NUM_FEATURES, NUM_TOKENS

    batch, _, _ = setup
    cond, uncond = policies_for("l1", "va", None, None)
    unit = Unit("l1", "va", batch, cond, uncond, 0, 1)
    n, omega = 4, jnp.float32(2.5)
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    obs = {
        "proprio": jax.random.uniform(k1, (n, 7), minval=-0.5, maxval=0.5),
        "objects": 0.1 * jax.random.normal(k2, (n, NUM_TOKENS, NUM_FEATURES)),
        "object_mask": jnp.ones((n, NUM_TOKENS), bool).at[:, -2:].set(False),
    }
    per_task = jnp.asarray(batch.tokens_for(cond.config))
    tokens = per_task[jnp.arange(n) % per_task.shape[0]]
    rng, progress = jax.random.PRNGKey(1), jnp.zeros(n)
    touched = jnp.asarray([False, True, False, True])
    const, p_const = guided_apply_for(unit, "final", "constant")
    guided = {
        w: jax.jit(const)(p_const, obs, tokens, rng, w, progress, touched) for w in (1.0, 2.5)
    }
    assert float(jnp.abs(guided[2.5] - guided[1.0]).max()) > 1e-3  # guidance changes the chunk
    apply, _ = guided_apply_for(unit, "final", "after_first_contact")
    counted = CountingApply(apply)
    program = jax.jit(counted)
    for reverse, (untouched_w, touched_w) in ((True, (2.5, 1.0)), (False, (1.0, 2.5))):
        _, params = guided_apply_for(
            unit, "final", "after_first_contact", ScheduleParams.create(1.0, reverse)
        )
        got = program(params, obs, tokens, rng, omega, progress, touched)
        np.testing.assert_allclose(got[0::2], guided[untouched_w][0::2], atol=1e-6, rtol=0)
        np.testing.assert_allclose(got[1::2], guided[touched_w][1::2], atol=1e-6, rtol=0)
    assert counted.traces == 1


def test_a_recorded_rollout_is_the_evaluators_trial(setup, single, reseeded):
    """``make_rollout(record=...)``, unbatched, runs the trial the vmapped evaluator scored (the
    same reset, rng and policy inputs: metrics equal up to float rounding of the batched policy
    call), and records what was executed: no-ops while waiting, then the policy's actions."""
    batch, apply, params = setup
    _, swept, _, _, _ = single
    env = Env(batch.scene)
    rollout = make_rollout(env, apply, CFG, record=lambda s, a: {"action": a, "step": s.step})
    j = int(np.flatnonzero((batch.task_index == 1) & (batch.omega == 1.0))[0])
    ti, trial = int(batch.task_index[j]), int(batch.trial[j])
    task = jax.tree.map(lambda x: x[ti], batch.params)
    rng = trial_rng(3, batch.tasks[ti].index, trial)
    args = (jnp.asarray(batch.tokens[ti]), rng, jnp.float32(batch.omega[j]), batch.horizons[ti])
    recorded = jax.jit(rollout)
    metrics, steps, rec = recorded(params, task, *args)
    for f in (f for f in FIELDS if f != "grasp_pos"):
        np.testing.assert_array_equal(getattr(metrics, f), np.asarray(getattr(swept, f))[j], f)
    np.testing.assert_allclose(metrics.grasp_pos, np.asarray(swept.grasp_pos)[j], atol=1e-4)
    # another base seed, given to the compiled evaluator as an input, is that seed's trial
    other = reseeded[1]
    rng4 = trial_rng(4, batch.tasks[ti].index, trial)
    metrics4, _, _ = recorded(params, task, args[0], rng4, *args[2:])
    for f in (f for f in FIELDS if f != "grasp_pos"):
        np.testing.assert_array_equal(getattr(metrics4, f), np.asarray(getattr(other, f))[j], f)
    np.testing.assert_allclose(metrics4.grasp_pos, np.asarray(other.grasp_pos)[j], atol=1e-4)
    total = CFG.wait_steps + CFG.max_steps
    assert int(steps) == total and rec["action"].shape == (total, 7)
    np.testing.assert_array_equal(rec["step"], np.arange(total))
    np.testing.assert_array_equal(
        rec["action"][: CFG.wait_steps], np.tile(NOOP, (CFG.wait_steps, 1))
    )
    assert np.abs(np.asarray(rec["action"][CFG.wait_steps :, :3])).max() > 0.1  # the policy moves
    with pytest.raises(ValueError, match="full scan"):
        make_rollout(env, apply, CFG, axis_name="trials", record=lambda s, a: a)
