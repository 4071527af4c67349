"""Every task of every suite compiles, resets and steps; fixture templates and object proxies.

The MJX part compiles one function per topology bucket (all suites' tasks grouped the way the
evaluator groups them) and runs every task of the bucket through it in one vmapped call; each
compile costs 20-40 s on the CI CPU, so the compiled rollouts are module-scoped and shared.
The scripted expert's >= 90% check on every suite is `slow` (`pytest -m slow`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_cf.env.env import Env
from mjx_cf.evaluate.runner import group_by_bucket, trial_rng
from mjx_cf.scenes import compile as C
from mjx_cf.scenes import registry as R
from mjx_cf.scenes import templates as T
from mjx_cf.scenes.layouts import get_layout, load_categories

ALL_TASKS = tuple(t for s in R.SUITES for t in R.get_suite(s))
GROUPS = group_by_bucket(ALL_TASKS)
STEPS = 4
# a gentle push towards the table and a closing gripper: contacts happen in a few steps
ACTION = jnp.array([0.3, 0.2, -1.0, 0.0, 0.0, 0.4, 1.0], jnp.float32)


def _bucket_id(group) -> str:
    return group[0].name


# ---------------------------------------------------------------------------------- host side


def test_buckets_share_fixtures_and_fit_the_token_budget():
    keys = [C.bucket_key(t) for t in ALL_TASKS]
    merged = C.merge_keys(keys)
    assert len(merged) == len({k.fixtures for k in keys}) == len(GROUPS)
    for key in merged:
        tokens = sum(n for _, n in key.slots) + len(key.fixtures)
        assert tokens <= C.NUM_TOKENS, (key.name, tokens)
    for suite in R.SUITES:
        assert len(group_by_bucket(R.get_suite(suite))) <= 5, suite


@pytest.mark.parametrize("key, tasks", GROUPS, ids=[_bucket_id(g) for g in GROUPS])
def test_every_task_encodes_for_its_bucket(key, tasks):
    scene = C.build_scene(key)
    for i, task in enumerate(tasks):
        p = C.task_params(scene, task, i)
        assert p.present.sum() == len(C.task_objects(task)), task.name
        # every articulation predicate names a joint of the scene; every region is a known one
        ops = p.pred_op
        for row, preds in enumerate((task.faithful, task.biased)):
            for k, pred in enumerate(preds):
                assert C.OPS[ops[row, k]] == pred.op
                if pred.op in ("open", "close", "turnon", "turnoff"):
                    assert scene.art_names[p.pred_subj[row, k]] == pred.args[0]
        # fixtures carry their LIBERO placement yaw
        for k, b in enumerate(scene.fixture_body):
            q = p.body_quat[b]
            np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-5)
            assert abs(q[1]) < 1e-6 and abs(q[2]) < 1e-6, scene.fixture_names[k]


def test_fixture_regions_carry_libero_names():
    """Every region LIBERO defines on a fixture of a scene exists under the same name; regions of
    fixtures absent from the scene (libero_goal's bowl_drainer_1) are ignored."""
    cats = load_categories()
    checked = 0
    for task in ALL_TASKS:
        layout = get_layout(task.layout)
        scene = C.build_scene(C.bucket_key(task))
        names = {r.name for r in scene.fixed_regions}
        fixtures = {f.name for f in layout.fixtures if cats[f.category].template != "table"}
        for reg in layout.regions:
            if reg.target in fixtures:
                assert reg.name in names, (task.layout, reg.name, sorted(names))
                checked += 1
    assert checked > 0
    # articulations the predicates read are named like LIBERO's regions / instances
    scene = C.build_scene(C.bucket_key(R.get_suite("libero_goal")[0]))
    assert set(scene.art_names) == {
        "wooden_cabinet_1_top_region",
        "wooden_cabinet_1_middle_region",
        "wooden_cabinet_1_bottom_region",
        "flat_stove_1",
    }


@pytest.mark.parametrize("category", sorted(T.HANDLES))
def test_handled_objects_keep_their_extents_and_fit_the_gripper(category):
    from mjx_cf.scenes.gripper import FINGER_OPEN

    size = C.proxy_size(category)
    h = T.HANDLES[category]
    (r0, base, p0), (r1, half, pos) = T.object_geoms(load_categories()[category].template, size, h)
    assert (r0, r1) == ("base", "wall")
    a, b = h.axis, 1 - h.axis
    # the handle sticks out of the body and ends at the measured extent
    assert abs(pos[a]) == pytest.approx(base[a] + half[a])
    if not h.round_body:
        assert 2 * (base[a] + half[a]) == pytest.approx(size[a])
        assert 2 * base[b] == pytest.approx(size[b])
    # the fingers close across it, and the body is too wide to be grasped across
    assert 2 * half[b] < FINGER_OPEN
    assert 2 * min(base[0], base[1]) > 2 * FINGER_OPEN - 0.01
    np.testing.assert_allclose(p0, 0.0)


def test_objects_without_handle_hide_a_tiny_one_inside():
    (_, base, _), (role, half, pos) = T.object_geoms("solid", (0.06, 0.08, 0.02))
    assert role == "wall" and np.all(half < 1e-3)
    assert np.all(np.abs(pos) + half < base)  # inside the body: never touched
    assert np.any(pos != 0)  # off the body frame (MuJoCo's geom_sameframe would pin it)


def test_unknown_fixture_template_names_the_supported_ones():
    with pytest.raises(ValueError, match="supported: cabinet, stove, microwave, rack, caddy"):
        T.fixture("bowl_drainer", "bowl_drainer_1", (0.1, 0.1, 0.1), (0.5, 0.5, 0.5))


# ---------------------------------------------------------------------------------- MJX


@pytest.fixture(scope="module")
def rollouts():
    """Per bucket: (scene, tasks, compiled fn, trace counter), built lazily and shared."""
    cache = {}

    def get(key, tasks):
        if key not in cache:
            scene = C.build_scene(key)
            env = Env(scene)
            params = C.stack_params([C.task_params(scene, t, i) for i, t in enumerate(tasks)])
            traces = []  # chex.assert_max_traces keys on the code location: one counter per bucket

            def run(params, ti):
                traces.append(1)  # Python side effect: runs once per trace
                task = jax.tree.map(lambda x: x[ti], params)
                s0 = env.reset(task, trial_rng(0, task.task_id, 0))

                def body(s, _):
                    s = env.step(s, ACTION)
                    return s, (s.data.qpos, env.observe(s)["objects"])

                s, (qpos, obs) = jax.lax.scan(body, s0, None, length=STEPS)
                return s0.data.qpos, qpos, obs, s.metrics.invalid, s.step

            fn = jax.jit(jax.vmap(run, in_axes=(None, 0)))
            out = jax.device_get(fn(params, jnp.arange(len(tasks))))
            cache[key] = (scene, out, traces)
        return cache[key]

    return get


def _reset_cases():
    """Every bucket. The default run keeps the fewest buckets that hold a task of every suite
    (largest first: three buckets, 94 tasks); the others, holding 2-4 LIBERO-10 / CF-Long /
    CF-OOD tasks each at one 30-40 s compile each on the CI CPU, are `slow`, which keeps the
    default suite nearer its 20-minute budget (`pytest -m slow` checks them)."""
    keep, covered = [], set()
    for g in sorted(GROUPS, key=lambda g: -len(g[1])):
        suites = {t.suite for t in g[1]}
        if not suites <= covered:
            keep.append(g)
            covered |= suites
    return [
        pytest.param(
            *g,
            id=_bucket_id(g),
            marks=[] if any(g is k for k in keep) else [pytest.mark.slow],
        )
        for g in GROUPS
    ]


@pytest.mark.parametrize("key, tasks", _reset_cases())
def test_every_task_resets_and_steps_without_nan(rollouts, key, tasks):
    scene, (q0, qpos, obs, invalid, steps), traces = rollouts(key, tasks)
    n = len(tasks)
    assert len(traces) == 1  # one trace (one compile) for the whole bucket
    assert q0.shape == (n, scene.mj_model.nq) and qpos.shape == (n, STEPS, scene.mj_model.nq)
    assert np.all(np.isfinite(q0)) and np.all(np.isfinite(qpos)) and np.all(np.isfinite(obs))
    assert not invalid.any()
    np.testing.assert_array_equal(steps, STEPS)
    # present objects start on the table or on a fixture (not parked, not below the table)
    for i, task in enumerate(tasks):
        p = C.task_params(scene, task, i)
        z = q0[i, scene.slot_qpos[p.present] + 2]
        assert np.all(z > 0) and np.all(z < 0.5), (task.suite, task.name, z)


# ---------------------------------------------------------------------------------- expert


@pytest.mark.slow
@pytest.mark.parametrize("suite", R.SUITES)
def test_expert_solves_every_task(suite):
    """The scripted expert reaches >= 90% on every task (4 seeded trials, seed 0)."""
    from mjx_cf.evaluate.check import check_tasks

    assert check_tasks(R.get_suite(suite), trials=4, seed=0, parity_states=50) == 0


# ---------------------------------------------------------------------------------- expert helpers


@pytest.mark.parametrize("period", [np.pi, 2 * np.pi])
def test_yaw_targets_stay_in_the_gripper_range_and_are_stable(period):
    from mjx_cf.expert.expert import YAW_LIMIT, _in_range

    rng = np.random.default_rng(0)
    yaws = rng.uniform(-YAW_LIMIT, YAW_LIMIT, 200)
    targets = rng.uniform(-3 * np.pi, 3 * np.pi, 200)
    d = np.asarray(jax.vmap(lambda y, t: _in_range(y, t - y, period))(yaws, targets))
    reached = yaws + d
    assert np.all(np.abs(reached) <= YAW_LIMIT + 1e-5)
    # an equivalent of the target (modulo the period) unless the range's end clips it
    err = np.abs((reached - targets + period / 2) % period - period / 2)
    clipped = np.isclose(np.abs(reached), YAW_LIMIT, atol=1e-5)
    assert np.all((err < 1e-4) | clipped)
    # stable: after moving part of the way, the same target is kept
    d2 = np.asarray(jax.vmap(lambda y, t: _in_range(y, t - y, period))(yaws + 0.3 * d, targets))
    np.testing.assert_allclose(yaws + 0.3 * d + d2, reached, atol=1e-4)


def test_footprint_fit_in_a_narrow_compartment():
    from mjx_cf.expert.expert import _fits

    book, slot = jnp.array([0.029, 0.11]), jnp.array([0.028, 0.062, 0.06])  # caddy compartment
    assert bool(_fits(book, 0.0, slot)) and bool(_fits(book, np.pi, slot))
    assert not bool(_fits(book, np.pi / 2, slot)) and not bool(_fits(book, np.pi / 4, slot))
