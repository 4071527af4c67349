"""Env, grounding and expert on the CF-Spatial bucket: parity with C MuJoCo, identities, latches.

Compiled functions are module-scoped and shared (each MJX compile costs 20-40 s on the CI CPU).
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_cf.env.env import ActionError, Env
from mjx_cf.evaluate.rollout import RolloutConfig, make_expert_rollout
from mjx_cf.evaluate.runner import trial_rng
from mjx_cf.grounding import contacts, predicates
from mjx_cf.grounding.parity import host_model, touch_agreement
from mjx_cf.scenes import compile as C
from mjx_cf.scenes import gripper
from mjx_cf.scenes.registry import get_suite

SUITE = get_suite("libero_cf_spatial")
# a representative subset: cookie box, ramekin, second bowl (wall grasp), bowl on the stove
TASKS = [SUITE[0], SUITE[1], SUITE[6], SUITE[12]]
HORIZON = 100


@pytest.fixture(scope="module")
def scene():
    return C.build_scene(C.merge_keys([C.bucket_key(t) for t in SUITE])[0])


@pytest.fixture(scope="module")
def env(scene):
    return Env(scene)


@pytest.fixture(scope="module")
def params(scene):
    return C.stack_params([C.task_params(scene, t, i) for i, t in enumerate(TASKS)])


@pytest.fixture(scope="module")
def vreset(env):
    return jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="module")
def vstep(env):
    return jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="module")
def expert_runs(env, params):
    """Faithful and biased expert rollouts of TASKS x 2 trials (one compile, row is traced)."""
    cfg = RolloutConfig(max_steps=HORIZON, wait_steps=0)

    def run(row, ti, trial):
        rollout = make_expert_rollout(env, cfg, row)
        task = jax.tree.map(lambda x: x[ti], params)
        return rollout(task, trial_rng(0, ti, trial))

    fn = jax.jit(jax.vmap(run, in_axes=(None, 0, 0)))
    ti = jnp.repeat(jnp.arange(len(TASKS)), 2)
    tr = jnp.tile(jnp.arange(2), len(TASKS))
    return jax.device_get(fn(0, ti, tr)), jax.device_get(fn(1, ti, tr))


def _one(params, i):
    return jax.tree.map(lambda x: x[i], params)


def test_suite_shares_one_bucket():
    keys = C.merge_keys([C.bucket_key(t) for t in SUITE])
    assert len(keys) == 1
    focused = get_suite("libero_cf_spatial_focused")
    assert C.merge_keys([C.bucket_key(t) for t in focused])[0].fixtures == keys[0].fixtures


def test_reset_deterministic_and_valid(scene, vreset, params):
    rngs = jnp.stack([jax.random.PRNGKey(3)] * len(TASKS))
    a, b = vreset(params, rngs), vreset(params, rngs)
    chex.assert_trees_all_equal(a.data.qpos, b.data.qpos)
    other = vreset(params, jnp.stack([jax.random.PRNGKey(4)] * len(TASKS)))
    assert not np.allclose(a.data.qpos, other.data.qpos)
    assert np.all(np.isfinite(np.asarray(a.data.qpos)))
    # present objects start inside the workspace, absent ones are parked
    pos = np.asarray(a.data.xpos)[:, scene.slot_body]
    present = np.asarray(params.present)
    assert np.all(np.abs(pos[present][:, :2]) < 0.6)
    assert np.all(pos[~present][:, 0] > 1.0)


def test_step_parity_with_c_mujoco(scene, vreset, vstep, params):
    """A few control steps of MJX vs C MuJoCo (mj_step) on the same model and task geometry."""
    state = vreset(params, jax.random.split(jax.random.PRNGKey(0), len(TASKS)))
    action = jnp.tile(jnp.array([0.6, -0.3, -0.8, 0, 0, 0.4, 0.5]), (len(TASKS), 1))
    s = state
    for _ in range(3):
        s = vstep(s, action)
    host = jax.tree.map(np.asarray, params)
    for i in range(len(TASKS)):
        m = host_model(scene, _one(host, i))
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(state.data.qpos[i])
        d.qvel[:] = np.asarray(state.data.qvel[i])
        for _ in range(3):
            qg = d.qpos[scene.gripper_qpos].astype(np.float32)
            d.ctrl[:] = np.asarray(gripper.action_to_ctrl(jnp.asarray(qg), action[i]))
            for _ in range(C.SUBSTEPS):
                mujoco.mj_step(m, d)
        np.testing.assert_allclose(np.asarray(s.data.qpos[i]), d.qpos, atol=2e-3)


def test_host_model_free_fall_at_g_with_task_masses(scene, params):
    """The C reference carries each task's masses into the mass matrix: every object held in the
    air accelerates at g, also those whose task mass is not the bucket's compiled one (C MuJoCo
    builds a free object's mass matrix from compile-time constants; stale, a half-mass object
    fell at g / 2). The JAX backend's qM diagonal holds the same task masses."""
    host = jax.tree.map(np.asarray, params)
    changed = 0
    for i in range(len(TASKS)):
        task = _one(host, i)
        m = host_model(scene, task)
        d = mujoco.MjData(m)
        for k in range(scene.num_slots):  # a row of objects 0.5 m above the table, apart
            adr = scene.slot_qpos[k]
            d.qpos[adr : adr + 7] = [0.3 * k - 0.6, 0.35, 0.5, 1, 0, 0, 0]
        mujoco.mj_forward(m, d)
        slot_bodies = set(np.asarray(scene.slot_body).tolist())
        touching = {int(m.geom_bodyid[g]) for c in d.contact[: d.ncon] for g in (c.geom1, c.geom2)}
        assert not touching & slot_bodies, "an object held in the air is in contact"
        for k in range(scene.num_slots):
            body = scene.slot_body[k]
            changed += not np.isclose(task.body_mass[body], scene.mj_model.body_mass[body])
            z_dof = m.jnt_dofadr[m.body_jntadr[body]] + 2
            np.testing.assert_allclose(d.qacc[z_dof], -9.81, rtol=1e-6, err_msg=f"slot {k}")
    assert changed, "no task here changes an object's mass: the check would not test anything"
    mj = C.task_model(scene, _one(params, 0))  # the JAX backend's mass matrix at qpos0
    jd = mjx.crb(mj, mjx.com_pos(mj, mjx.kinematics(mj, mjx.make_data(mj))))
    diag = np.diag(np.asarray(mjx.full_m(mj, jd)))
    z = [m.jnt_dofadr[m.body_jntadr[b]] for b in scene.slot_body]
    np.testing.assert_allclose(diag[z], _one(host, 0).body_mass[scene.slot_body], rtol=1e-5)


def test_touch_flags_on_hand_built_states(scene, params):
    """Fingers closed around the cookie box touch it (and only it); lifted away, nothing."""
    host = jax.tree.map(np.asarray, params)
    task = _one(host, 0)  # cookie box task
    m = host_model(scene, task)
    slots = C.slot_assignment(scene, TASKS[0])
    s = slots["cookies_1"]
    d = mujoco.MjData(m)
    # objects on a row, cookie box at the origin
    for k in range(scene.num_slots):
        adr = scene.slot_qpos[k]
        d.qpos[adr : adr + 7] = [0.3 * k - 0.6, 0.35, task.size[k, 2] / 2, 1, 0, 0, 0]
    adr = scene.slot_qpos[s]
    d.qpos[adr : adr + 7] = [0.0, 0.0, task.size[s, 2] / 2, 1, 0, 0, 0]
    half_w = task.size[s, 0] / 2
    touching = [0.0, 0.0, 0.013, 0.0, half_w - 0.002, half_w - 0.002]
    apart = [0.0, 0.0, 0.25, 0.0, 0.04, 0.04]
    nt = scene.num_targets
    qposes = []
    for g in (touching, apart):
        d.qpos[scene.gripper_qpos] = g
        mujoco.mj_forward(m, d)
        flags_c = contacts.finger_touch_c(m, d, scene.geom_owner, scene.finger_geoms, nt)
        qposes.append(d.qpos.copy())
        expect = np.zeros(nt, bool)
        if g is touching:
            expect[s] = True
        np.testing.assert_array_equal(flags_c, expect)
    n = len(qposes)
    ag = touch_agreement(
        scene,
        jax.tree.map(lambda x: np.stack([x] * n), task),
        np.stack(qposes),
        np.zeros((n, m.nv)),
    )
    assert ag.agree == n, ag


def test_contact_accessor_rejects_unknown_backend():
    class Fake:
        _impl = object()

    with pytest.raises(contacts.ContactBackendError, match="JAX backend"):
        contacts.raw_contacts(Fake())


def _predicates_at(scene, task, spec, placed):
    """`predicates.evaluate_each` with every object parked in a row except `placed` (instance ->
    xyz; the plate stays at (0.1, 0.1) on the table), on C MuJoCo kinematics."""
    m = host_model(scene, task)
    slots = C.slot_assignment(scene, spec)
    d = mujoco.MjData(m)
    for k in range(scene.num_slots):
        adr = scene.slot_qpos[k]
        d.qpos[adr : adr + 7] = [0.3 * k - 0.6, 0.35, task.size[k, 2] / 2, 1, 0, 0, 0]
    p = slots["plate_1"]
    for name, xyz in {"plate_1": (0.1, 0.1, task.size[p, 2] / 2), **placed}.items():
        adr = scene.slot_qpos[slots[name]]
        d.qpos[adr : adr + 7] = [*xyz, 1, 0, 0, 0]
    mujoco.mj_kinematics(m, d)
    return predicates.evaluate_each(
        jax.tree.map(jnp.asarray, task),
        jnp.asarray(d.xpos),
        jnp.asarray(d.xmat.reshape(-1, 3, 3)),
        jnp.asarray(scene.slot_body),
        jnp.zeros(len(scene.art_names)),
    )


def test_predicates_on_hand_built_states(scene, params):
    """On(cookies, plate) true when resting on it, false beside it or lifted high."""
    task = _one(jax.tree.map(np.asarray, params), 0)
    c, p = (C.slot_assignment(scene, TASKS[0])[n] for n in ("cookies_1", "plate_1"))

    def holds(cookie_xyz):
        each = _predicates_at(scene, task, TASKS[0], {"cookies_1": cookie_xyz})
        return np.asarray(predicates.goals_hold(jax.tree.map(jnp.asarray, task), each))

    top = task.size[p, 2] + task.size[c, 2] / 2
    assert holds((0.1, 0.1, top + 0.001))[0]
    assert holds((0.12, 0.08, top + 0.005))[0]
    assert not holds((0.3, 0.1, task.size[c, 2] / 2))[0]  # beside the plate
    assert not holds((0.1, 0.1, top + 0.1))[0]  # lifted above it
    assert not holds((0.1, 0.1, top + 0.001))[1]  # the biased goal is about the bowl


def test_atoms_of_a_two_step_goal(scene):
    """A LIBERO-10-style goal of two atoms: one placed object counts 1 of 2 and is no success."""
    two = dataclasses.replace(TASKS[0], faithful=TASKS[0].faithful + TASKS[1].faithful)
    task = jax.tree.map(np.asarray, C.task_params(scene, two, 0))
    slots = C.slot_assignment(scene, two)
    top = {
        n: task.size[slots["plate_1"], 2] + task.size[slots[n], 2] / 2 + 0.001
        for n in ("cookies_1", "glazed_rim_porcelain_ramekin_1")
    }
    tj = jax.tree.map(jnp.asarray, task)
    for placed, atoms in [((), 0), (("cookies_1",), 1), (tuple(top), 2)]:
        each = _predicates_at(scene, task, two, {n: (0.1, 0.1, top[n]) for n in placed})
        assert int(predicates.atoms_holding(tj, each)[0]) == atoms, placed
        assert bool(predicates.goals_hold(tj, each)[0]) == (atoms == 2), placed


def test_nan_action_marks_trial_invalid_without_touching_batch(vreset, vstep, params):
    state = vreset(params, jax.random.split(jax.random.PRNGKey(1), len(TASKS)))
    a = jnp.zeros((len(TASKS), 7)).at[:, 6].set(-1.0)
    bad = a.at[1, 0].set(jnp.nan)
    s_bad, s_ok = vstep(state, bad), vstep(state, a)
    inv = np.asarray(s_bad.metrics.invalid)
    assert inv.tolist() == [False, True, False, False]
    assert np.all(np.isfinite(np.asarray(s_bad.data.qpos)))
    np.testing.assert_array_equal(
        np.asarray(s_bad.data.qpos)[[0, 2, 3]], np.asarray(s_ok.data.qpos)[[0, 2, 3]]
    )


def test_wrong_action_shape_is_a_clear_error(env, vreset, params):
    batch = vreset(params, jax.random.split(jax.random.PRNGKey(0), len(TASKS)))
    state = jax.tree.map(lambda x: x[0], batch)  # one trial (the check runs before any compute)
    with pytest.raises(ActionError, match=r"shape \(7,\)"):
        env.step(state, jnp.zeros(6))


def test_vmap_equals_loop_and_batch_independence(vreset, vstep, params):
    rngs = jax.random.split(jax.random.PRNGKey(5), len(TASKS))
    a = jnp.tile(jnp.array([0.3, 0.2, -0.5, 0, 0, 0, -1.0]), (len(TASKS), 1))
    batched = vstep(vreset(params, rngs), a)
    # the same trials in a batch of one, one by one: identical results
    for i in range(len(TASKS)):
        p1 = jax.tree.map(lambda x, i=i: x[i : i + 1], params)
        single = vstep(vreset(p1, rngs[i : i + 1]), a[i : i + 1])
        np.testing.assert_allclose(
            np.asarray(single.data.qpos[0]), np.asarray(batched.data.qpos[i]), atol=1e-5
        )


def test_expert_solves_faithful_tasks(expert_runs):
    faithful, _ = expert_runs
    assert np.all(faithful.faithful_success), faithful.faithful_success
    assert np.all(faithful.faithful_grounding)
    assert not np.any(faithful.biased_success)
    assert not np.any(faithful.invalid)
    # every atom of the instructed goal held (all one-atom goals here)
    assert faithful.faithful_subgoals.tolist() == [len(t.faithful) for t in TASKS for _ in range(2)]


def test_biased_flags_fire_when_expert_does_the_training_task(expert_runs):
    """The metric's own check: an expert aimed at the wrong (training) target sets the biased flags."""
    _, biased = expert_runs
    assert np.all(biased.biased_grounding) and np.all(biased.biased_success)
    assert not np.any(biased.faithful_success)
    assert not np.any(biased.faithful_subgoals)  # the instructed object never reached its goal


def test_touching_an_articulation_grounds_its_fixture(env, scene, vreset, params):
    """Grounding is on root objects: a drawer touch counts for its cabinet, not for other targets."""
    cab = scene.fixture_names.index("wooden_cabinet_1")
    drawers = [k for k in range(len(scene.art_names)) if scene.art_fixture[k] == cab]
    assert drawers, scene.art_names
    S, NA = scene.num_slots, len(scene.art_names)
    cab_target = S + NA + cab
    np.testing.assert_array_equal(scene.target_root[S + np.asarray(drawers)], cab_target)
    state = jax.tree.map(
        lambda x: x[0], vreset(params, jax.random.split(jax.random.PRNGKey(0), len(TASKS)))
    )
    targets = np.full_like(np.asarray(state.task.targets), -1)
    targets[0, 0] = cab_target  # faithful: the cabinet
    targets[1, 0] = 0  # biased: slot 0
    state = state.replace(task=state.task.replace(targets=jnp.asarray(targets)))
    nt = scene.num_targets
    for touched, want in (
        (S + drawers[0], (True, False)),
        (0, (False, True)),
        (None, (False, False)),
    ):
        touch = (
            jnp.zeros(nt, bool) if touched is None else jnp.zeros(nt, bool).at[touched].set(True)
        )
        m = env._update_metrics(state, state.data, touch, jnp.int32(1), jnp.bool_(False))
        assert (bool(m.faithful_grounding), bool(m.biased_grounding)) == want, touched
