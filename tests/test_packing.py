"""Buckets packed into union programs (`runner.pack_buckets`, `mjx_cf.sweep --pack-buckets`).

A union holds the fixtures and slots of several topology buckets; a task runs in it with the
fixtures its layout lacks parked out of reach and left out of its observation, its placement
draws and observation tokens in its own bucket's order. Host side: the plan covers every task
once within the token and region limits, the default (unpacked) encoding is the identity, a
union's encoding follows the own bucket. Device side (one compile per scene, module-scoped):
a task's trials start from the same states and give the same observations in its own bucket
and in a union; `slow`: they stay together over 30 control steps, and the
evaluator's records of a packed plan are the unpacked plan's.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_cf.env.env import Env
from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.evaluate.runner import (
    PACK_BELOW,
    Evaluator,
    group_by_bucket,
    make_trials,
    records,
    trial_rng,
)
from mjx_cf.evaluate.sweep import Unit, guided_apply_for, policies_for
from mjx_cf.scenes import compile as C
from mjx_cf.scenes import registry as R

CF = tuple(t for s in R.SUITES if "cf" in s for t in R.get_suite(s))
ALL = tuple(t for s in R.SUITES for t in R.get_suite(s))
LONG = {k.name: (k, sub) for k, sub in group_by_bucket(R.get_suite("libero_cf_long"))}
OWN, (OWN_TASK, *_) = LONG["microwave|solidx2"]
OTHER, _ = LONG["white_cabinet+wine_rack|open_containerx1,solidx1"]
# the other bucket first: the microwave task's two solids move from slots 0, 1 to 1, 2
UNION = C.union_key([OTHER, OWN])
TRIALS = 4
ACTION = jnp.array([0.3, -0.2, -0.5, 0.0, 0.0, 0.0, -1.0], jnp.float32)


def _plan(tasks, trials, omegas=(1.0,)):
    return make_trials(tasks, trials, omegas, pack_below=PACK_BELOW)


# ---------------------------------------------------------------------------------- host side


def test_union_key_holds_every_bucket():
    assert UNION.fixtures == OTHER.fixtures + OWN.fixtures
    slots = dict(UNION.slots)
    for key in (OWN, OTHER):
        assert all(slots[t] >= n for t, n in key.slots)
    assert slots == {"open_container": 1, "solid": 2}
    assert C.num_tokens(UNION) == 3 + 3


@pytest.mark.parametrize("tasks", [CF, ALL], ids=["libero_cf", "every_suite"])
@pytest.mark.parametrize("trials", [1, 10, 50])
def test_packed_plan_covers_every_task_once_within_the_limits(tasks, trials):
    plain, packed = make_trials(tasks, trials, (1.0,)), _plan(tasks, trials)
    assert sorted(t.name + t.suite for b in packed for t in b.tasks) == sorted(
        t.name + t.suite for t in tasks
    )
    assert len(packed) < len(plain)  # something was packed
    own_of = {(t.suite, t.name): b.scene.key for b in plain for t in b.tasks}
    for b in packed:
        assert C.num_tokens(b.scene.key) <= C.NUM_TOKENS
        owns = b.own_keys or (b.scene.key,) * len(b.tasks)
        assert [own_of[t.suite, t.name] for t in b.tasks] == list(owns)
        if b.own_keys:  # a union: of small buckets, all with the union's scan length
            assert len(set(owns)) > 1
            for own in set(owns):
                sub = [t for t, o in zip(b.tasks, owns, strict=True) if o == own]
                assert len(sub) * trials < PACK_BELOW
                assert max(t.max_steps for t in sub) == b.max_steps
        else:  # a bucket left alone is the unpacked plan's
            assert any(b.scene.key == p.scene.key and b.tasks == p.tasks for p in plain)


def test_pack_below_zero_is_the_bucket_plan():
    plain = make_trials(CF, 2, (1.0,))
    assert [(b.scene.key, list(b.tasks)) for b in plain] == group_by_bucket(CF)
    assert all(b.own_keys == () for b in plain)


def test_a_task_in_its_own_bucket_is_encoded_as_before_packing():
    """The identity encoding keeps every unpacked result: draws and tokens in slot order."""
    for key, tasks in group_by_bucket(ALL):
        scene = C.build_scene(key)
        for t in tasks:
            p = C.task_params(scene, t, t.index)
            np.testing.assert_array_equal(p.slot_draw, np.arange(scene.num_slots))
            np.testing.assert_array_equal(p.token_src, np.arange(C.NUM_TOKENS))
            assert p.fixture_present.all(), t.name


def test_a_union_encodes_each_task_in_its_own_buckets_order():
    for b in _plan(CF, 50):
        if not b.own_keys:
            continue
        union = b.scene
        S, NF = union.num_slots, len(union.fixture_names)
        for ti, (t, own) in enumerate(zip(b.tasks, b.own_keys, strict=True)):
            p = jax.tree.map(lambda x, ti=ti: np.asarray(x)[ti], b.params)
            own_scene = C.build_scene(own)
            mine, theirs = C.slot_assignment(union, t), C.slot_assignment(own_scene, t)
            for name, s in mine.items():
                assert p.slot_draw[s] == theirs[name]  # the same placement draw
                assert p.token_src[theirs[name]] == s  # at the own bucket's token position
            S_own = own_scene.num_slots
            for k, fname in enumerate(own_scene.fixture_names):
                assert p.token_src[S_own + k] == S + union.fixture_names.index(fname)
            zero = S + NF
            n_own = S_own + len(own_scene.fixture_names)
            assert (p.token_src[n_own:] == zero).all()
            src = np.asarray(p.token_src)[:n_own]  # the own bucket's empty slots read zero
            fixtures = [S + union.fixture_names.index(f) for f in own_scene.fixture_names]
            assert sorted(src[src != zero]) == sorted([*mine.values(), *fixtures])
            assert (src == zero).sum() == S_own - len(mine)
            present = set(own_scene.fixture_names)
            for k, fname in enumerate(union.fixture_names):
                assert p.fixture_present[k] == (fname in present)
                if fname not in present:  # parked far from the workspace and the parked slots
                    assert np.linalg.norm(p.fixture_pos[k, :2]) > 1.5
            # goals name the same slots and regions by name
            names_u = C.target_names(union, t)
            names_o = C.target_names(own_scene, t)
            for row in range(2):
                for k in range(C.MAX_TARGETS):
                    tu = b.params.targets[ti, row, k]
                    if tu >= 0:
                        assert names_u[tu] in names_o


def test_task_params_names_a_missing_fixture_and_the_fix():
    caddy = C.build_scene(LONG["desk_caddy|solidx2"][0])
    with pytest.raises(C.SceneError, match=r"microwave_1.*not in the bucket.*bucket_key"):
        C.task_params(caddy, OWN_TASK, 0)
    with pytest.raises(C.SceneError, match=r"microwave_1.*not in the own bucket"):
        C.task_params(C.build_scene(UNION), OWN_TASK, 0, own=OTHER)


# -------------------------------------------------------------------------------- device side


def _rollout(key, own, steps):
    """jit(vmap) of reset -> observe -> `steps` control steps of ACTION, for OWN_TASK."""
    scene = C.build_scene(key)
    env = Env(scene)
    p = jax.tree.map(jnp.asarray, C.task_params(scene, OWN_TASK, OWN_TASK.index, own=own))

    def one(rng):
        s = env.reset(p, rng)
        obs0 = env.observe(s)
        if steps:  # (a scan of 0 steps would still compile the step)
            s, _ = jax.lax.scan(lambda s, _: (env.step(s, ACTION), None), s, None, steps)
        return obs0, s.data.qpos, s.data.xpos

    rngs = jax.vmap(lambda i: trial_rng(7, OWN_TASK.index, i))(jnp.arange(TRIALS))
    return scene, jax.jit(jax.vmap(one))(rngs)


def _slot_qpos(scene, qpos):
    adr = {n: scene.slot_qpos[s] for n, s in C.slot_assignment(scene, OWN_TASK).items()}
    return {n: np.asarray(qpos[..., a : a + 7]) for n, a in adr.items()}


@pytest.fixture(scope="module")
def start():
    """Own bucket and union, reset and observed (no step compiled)."""
    return _rollout(OWN, None, 0), _rollout(UNION, OWN, 0)


def test_a_union_starts_a_task_where_its_own_bucket_does(start):
    (own_sc, (obs_o, q_o, _)), (un_sc, (obs_u, q_u, xpos_u)) = start
    a, b = _slot_qpos(own_sc, q_o), _slot_qpos(un_sc, q_u)
    assert a.keys() == b.keys() and len(a) == 2
    for n in a:  # the same draws; mjx.forward differs in float rounding only (more bodies)
        np.testing.assert_allclose(a[n], b[n], atol=1e-6, err_msg=n)
    # the policy sees the own bucket's tokens, in its order; the parked fixtures are left out
    np.testing.assert_array_equal(obs_o["object_mask"], obs_u["object_mask"])
    np.testing.assert_allclose(obs_o["objects"], obs_u["objects"], atol=1e-6)
    np.testing.assert_allclose(obs_o["proprio"], obs_u["proprio"], atol=1e-6)
    parked = [un_sc.fixture_body[un_sc.fixture_names.index(n)] for n, _ in OTHER.fixtures]
    assert (np.linalg.norm(np.asarray(xpos_u)[:, parked, :2], axis=-1) > 1.5).all()


@pytest.mark.slow
def test_a_union_steps_a_task_as_its_own_bucket_does():
    steps = 30
    own_sc, (_, q_o, _) = _rollout(OWN, None, steps)
    un_sc, (_, q_u, _) = _rollout(UNION, OWN, steps)
    a, b = _slot_qpos(own_sc, q_o), _slot_qpos(un_sc, q_u)
    for n in a:  # measured 2.6e-5 m after 30 steps on this CPU (tools/union_parity_probe.py)
        np.testing.assert_allclose(a[n], b[n], atol=1e-4, err_msg=n)
    ga, gb = np.asarray(q_o)[:, own_sc.gripper_qpos], np.asarray(q_u)[:, un_sc.gripper_qpos]
    np.testing.assert_allclose(ga, gb, atol=1e-4)


@pytest.mark.slow
def test_a_packed_plan_gives_the_unpacked_plans_records():
    """CF-Long's small buckets through the evaluator with the bundled L1 CAG-VA policy, packed
    and not: the same trial records (touch targets by their own bucket's index)."""
    small = [
        dataclasses.replace(t, max_steps=40)
        for key, sub in LONG.values()
        if key.fixtures  # all but the 10-slot table bucket
        for t in sub
    ]
    cfg = RolloutConfig(max_steps=40, wait_steps=2, replan=4)
    cond, uncond = policies_for("l1", "va", None, None)
    out = {}
    for name, batches in (
        ("plain", make_trials(small, 2, (2.0,))),
        ("packed", _plan(small, 2, (2.0,))),
    ):
        recs = []
        for b in batches:
            b = dataclasses.replace(b, tokens=b.tokens_for(cond.config))
            apply, params = guided_apply_for(
                Unit("l1", "va", b, cond, uncond, 0, 1), "final", "constant"
            )
            n = len(b.task_index)
            ev = Evaluator(b, cfg, apply, seed=7, num_devices=1, chunk_size=n)
            recs += records(b, np.arange(n), ev.run_chunk(params, np.arange(n), n), {})
        out[name] = {(r["suite"], r["task"], r["seed"]): r for r in recs}
        if name == "packed":
            assert len(batches) < len(make_trials(small, 2, (2.0,)))
    assert out["plain"].keys() == out["packed"].keys()
    # measured on this CPU: every field equal in all 10 trials, grasp positions within 0.5 mm
    # (physics equal up to floating point: the union has more bodies)
    for k, r in out["plain"].items():
        q = out["packed"][k]
        for f in ("first_touched", "first_touched_name", "first_touch_step", "faithful_grounding",
                  "biased_grounding", "faithful_success", "biased_success",
                  "faithful_subgoals"):  # fmt: skip
            assert r[f] == q[f], (k, f, r[f], q[f])
        np.testing.assert_allclose(r["grasp_pos"], q["grasp_pos"], atol=2e-3, equal_nan=True)
    assert sum(r["first_touched"] >= 0 for r in out["plain"].values()) >= 5  # touches compared
