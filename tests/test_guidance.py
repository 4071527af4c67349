"""Guidance identities, fusion, shared noise, traced omega and schedules on toy NNX policies."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mjx_cf.guidance import (
    MODALITIES,
    GuidanceConfig,
    ScheduleParams,
    apply_modality,
    blind_observation,
    cag_mix,
    guidance_params,
    make_guided_apply,
    make_guided_policy,
    modality_mask,
    schedule_omega,
    stack_params,
)

B, H, L, T, F, K = 3, 4, 24, 10, 16, 5
ATOL = 1e-6


class ToyVLA(nnx.Module):
    """Tiny language + object-token policy with an L1 head and a flow head."""

    def __init__(self, rngs: nnx.Rngs):
        self.embed = nnx.Embed(32, 8, rngs=rngs)
        self.obj = nnx.Linear(F, 8, rngs=rngs)
        self.prop = nnx.Linear(7, 8, rngs=rngs)
        self.l1_out = nnx.Linear(8, H * 7, rngs=rngs)
        self.vel = nnx.Linear(8 + H * 7 + 1, H * 7, rngs=rngs)

    def encode(self, obs, tokens):
        lang_mask = (tokens != 0)[..., None]
        lang = (self.embed(tokens) * lang_mask).sum(1) / jnp.maximum(lang_mask.sum(1), 1)
        m = obs["object_mask"][..., None]
        vis = (self.obj(obs["objects"]) * m).sum(1) / jnp.maximum(m.sum(1), 1)
        return jnp.tanh(lang + vis + self.prop(obs["proprio"]))

    def l1(self, obs, tokens):
        return jnp.tanh(self.l1_out(self.encode(obs, tokens))).reshape(-1, H, 7)

    def velocity(self, ctx, x, t):
        inp = jnp.concatenate([ctx, x.reshape(x.shape[0], -1), t[:, None]], axis=-1)
        return 2.0 * jnp.tanh(self.vel(inp)).reshape(-1, H, 7)  # nonlinear in x


GRAPHDEF, PARAMS_C = nnx.split(ToyVLA(nnx.Rngs(0)))
_, PARAMS_U = nnx.split(ToyVLA(nnx.Rngs(1)))


def l1_apply(params, obs, tokens, rng):
    del rng
    return nnx.merge(GRAPHDEF, params).l1(obs, tokens)


def encode_fn(params, obs, tokens):
    return nnx.merge(GRAPHDEF, params).encode(obs, tokens)


def velocity_fn(params, ctx, x, t):
    return nnx.merge(GRAPHDEF, params).velocity(ctx, x, t)


def flow_apply(params, obs, tokens, rng):
    """The contract's sampler: x0 ~ N(0, 1), t_k = k * dt, x += v * dt, dt = 1 / K."""
    ctx = encode_fn(params, obs, tokens)
    x0 = jax.random.normal(rng, (tokens.shape[0], H, 7), jnp.float32)

    def step(x, k):
        t = jnp.full((tokens.shape[0],), k * (1.0 / K), jnp.float32)
        return x + velocity_fn(params, ctx, x, t) * (1.0 / K), None

    return jax.lax.scan(step, x0, jnp.arange(K, dtype=jnp.float32))[0]


APPLY = {"l1": l1_apply, "flow": flow_apply}


def make_inputs(seed=0):
    k = jax.random.split(jax.random.key(seed), 4)
    mask = jnp.arange(T)[None, :] < jnp.array([[4], [6], [10]])
    obs = {
        "proprio": jax.random.uniform(k[0], (B, 7)),
        "objects": jax.random.normal(k[1], (B, T, F)) * mask[..., None],
        "object_mask": mask,
    }
    tokens = jax.random.randint(k[2], (B, L), 1, 32) * (jnp.arange(L)[None] < 9)
    return obs, tokens.astype(jnp.int32), k[3]


def build(variant, head, flow_mode="final", **kw):
    config = GuidanceConfig(
        variant=variant, head=head, flow_mode=flow_mode, flow_steps=K, clip=(head == "l1"), **kw
    )
    uncond = PARAMS_U if variant in ("va", "va_lora") else None
    policy = make_guided_policy(
        APPLY[head], config, PARAMS_C, uncond, encode_fn=encode_fn, velocity_fn=velocity_fn
    )
    return config, jax.jit(policy)


def branches(variant, head, obs, tokens, rng):
    """Reference (a_c, a_u) from two separate, unfused calls of the plain policy."""
    apply = jax.jit(APPLY[head])
    null = jnp.zeros_like(tokens)
    p_u = PARAMS_U if variant in ("va", "va_lora") else PARAMS_C
    return apply(PARAMS_C, obs, tokens, rng), apply(p_u, obs, null, rng)


HEAD_MODES = [("l1", "final"), ("flow", "final"), ("flow", "velocity")]


@pytest.mark.parametrize("variant", ["tf", "va"])
@pytest.mark.parametrize("head,flow_mode", HEAD_MODES)
def test_omega_0_and_1_give_the_branches(variant, head, flow_mode):
    obs, tokens, rng = make_inputs()
    _, policy = build(variant, head, flow_mode)
    a_c, a_u = branches(variant, head, obs, tokens, rng)
    np.testing.assert_allclose(policy(obs, tokens, rng, jnp.float32(0.0)), a_u, atol=ATOL, rtol=0)
    np.testing.assert_allclose(policy(obs, tokens, rng, jnp.float32(1.0)), a_c, atol=ATOL, rtol=0)
    # The branches differ, so the identities above are not vacuous.
    assert float(jnp.abs(a_c - a_u).max()) > 1e-3


@pytest.mark.parametrize("variant", ["tf", "dropout", "va", "va_lora"])
@pytest.mark.parametrize("head", ["l1", "flow"])
def test_fused_final_mix_equals_two_separate_calls(variant, head):
    obs, tokens, rng = make_inputs(1)
    _, policy = build(variant, head, "final")
    a_c, a_u = branches(variant, head, obs, tokens, rng)
    for omega in (jnp.float32(1.7), jnp.array([0.0, 0.5, 3.0], jnp.float32)):
        expected = a_u + omega.reshape(-1, 1, 1) * (a_c - a_u)
        if head == "l1":
            expected = jnp.clip(expected, -1, 1)
        np.testing.assert_allclose(policy(obs, tokens, rng, omega), expected, atol=ATOL, rtol=0)


@pytest.mark.parametrize("variant", ["tf", "va"])
@pytest.mark.parametrize("head", ["l1", "flow"])
def test_one_fused_call(variant, head):
    """The plain policy is invoked (traced) once; tf+l1 sees one batch of 2B."""
    calls = []

    def recording_apply(params, obs, tokens, rng):
        calls.append(tokens.shape)
        return APPLY[head](params, obs, tokens, rng)

    config = GuidanceConfig(variant=variant, head=head, flow_steps=K)
    params = guidance_params(config, PARAMS_C, PARAMS_U if variant == "va" else None)
    guided = make_guided_apply(recording_apply, config)
    obs, tokens, rng = make_inputs()
    jax.jit(guided)(params, obs, tokens, rng, jnp.float32(1.5))
    expected = (2 * B, L) if (variant, head) == ("tf", "l1") else (B, L)
    assert calls == [expected]


@pytest.mark.parametrize("variant", ["tf", "va"])
def test_velocity_mode_matches_reference_euler_loop(variant):
    obs, tokens, rng = make_inputs(2)
    _, policy = build(variant, "flow", "velocity")
    null = jnp.zeros_like(tokens)
    p_u = PARAMS_U if variant == "va" else PARAMS_C
    omega = jnp.array([0.5, 1.5, 2.5], jnp.float32)
    ctx_c, ctx_u = encode_fn(PARAMS_C, obs, tokens), encode_fn(p_u, obs, null)
    x = jax.random.normal(rng, (B, H, 7), jnp.float32)
    for k in range(K):  # independent python-loop reference
        t = jnp.full((B,), k / K, jnp.float32)
        v_c, v_u = velocity_fn(PARAMS_C, ctx_c, x, t), velocity_fn(p_u, ctx_u, x, t)
        x = x + (v_u + omega[:, None, None] * (v_c - v_u)) / K
    np.testing.assert_allclose(policy(obs, tokens, rng, omega), x, atol=1e-5, rtol=0)
    # Velocity mixing is not the same thing as mixing final chunks.
    _, final_policy = build(variant, "flow", "final")
    assert float(jnp.abs(final_policy(obs, tokens, rng, omega) - x).max()) > 1e-4


def test_velocity_mode_counts_encode_once_per_branch_stack():
    calls = {"encode": [], "velocity": []}

    def enc(params, obs, tokens):
        calls["encode"].append(tokens.shape)
        return encode_fn(params, obs, tokens)

    def vel(params, ctx, x, t):
        calls["velocity"].append(x.shape)
        return velocity_fn(params, ctx, x, t)

    config = GuidanceConfig(variant="tf", head="flow", flow_mode="velocity", flow_steps=K)
    guided = make_guided_apply(flow_apply, config, enc, vel)
    obs, tokens, rng = make_inputs()
    jax.jit(guided)(PARAMS_C, obs, tokens, rng, jnp.float32(2.0))
    assert calls["encode"] == [(2 * B, L)]
    assert calls["velocity"] == [(2 * B, H, 7)]  # scan body traced once


@pytest.mark.parametrize(
    "variant,head,flow_mode,schedule",
    [
        ("tf", "l1", "final", "constant"),
        ("tf", "l1", "final", "linear"),
        ("va", "l1", "final", "cosine"),
        ("tf", "flow", "final", "after_first_contact"),
        ("va", "flow", "velocity", "denoise_linear"),
    ],
)
def test_jit_traces_once_across_omega_and_schedule_params(variant, head, flow_mode, schedule):
    config = GuidanceConfig(
        variant=variant, head=head, flow_mode=flow_mode, schedule=schedule, flow_steps=K
    )
    params = guidance_params(config, PARAMS_C, PARAMS_U if variant == "va" else None)
    guided = make_guided_apply(APPLY[head], config, encode_fn, velocity_fn)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(params, obs, tokens, rng, omega, progress, touched, sched):
        return guided(params, obs, tokens, rng, omega, progress, touched, sched)

    obs, tokens, rng = make_inputs()
    outs = []
    for i, omega in enumerate([0.0, 0.5, 1.0, 1.5, 3.0]):
        sched = ScheduleParams.create(omega_start=0.25 * i, reverse=i % 2 == 1)
        progress = jnp.full((B,), 0.2 * i, jnp.float32)
        touched = jnp.arange(B) < i
        outs.append(run(params, obs, tokens, rng, jnp.float32(omega), progress, touched, sched))
    assert len({np.asarray(o).tobytes() for o in outs}) == 5  # omega really changed the output


@pytest.mark.parametrize(
    "variant,head,flow_mode", [("tf", "l1", "final"), ("va", "flow", "velocity")]
)
def test_per_trial_omega_equals_loop_over_omega(variant, head, flow_mode):
    obs, tokens, rng = make_inputs(3)
    _, policy = build(variant, head, flow_mode)
    omegas = jnp.array([0.0, 1.25, 2.5], jnp.float32)
    per_trial = policy(obs, tokens, rng, omegas)
    for b in range(B):
        np.testing.assert_allclose(
            per_trial[b], policy(obs, tokens, rng, omegas[b])[b], atol=1e-5, rtol=0
        )
    # vmap over an omega axis (a sweep) equals the loop too.
    swept = jax.jit(jax.vmap(policy, in_axes=(None, None, None, 0)))(obs, tokens, rng, omegas)
    for i in range(len(omegas)):
        np.testing.assert_allclose(swept[i], policy(obs, tokens, rng, omegas[i]), atol=1e-5, rtol=0)


def test_single_branch_variants_and_ablations():
    obs, tokens, rng = make_inputs()
    null = jnp.zeros_like(tokens)
    expected = {
        "none": l1_apply(PARAMS_C, obs, tokens, rng),
        "vision_only": l1_apply(PARAMS_C, obs, null, rng),
        "language_only": l1_apply(PARAMS_C, blind_observation(obs), tokens, rng),
    }
    for variant, want in expected.items():
        _, policy = build(variant, "l1")
        np.testing.assert_allclose(policy(obs, tokens, rng, jnp.float32(7.0)), want, atol=ATOL)
    blind = blind_observation(obs)
    assert not np.any(np.asarray(blind["objects"]))
    np.testing.assert_array_equal(blind["object_mask"], obs["object_mask"])
    np.testing.assert_array_equal(blind["proprio"], obs["proprio"])
    assert float(jnp.abs(expected["language_only"] - expected["none"]).max()) > 1e-3


@pytest.mark.parametrize("head", ["l1", "flow"])
def test_single_branch_variants_share_one_program_with_a_traced_modality(head):
    obs, tokens, rng = make_inputs()
    config = GuidanceConfig(variant="none", head=head, flow_steps=K, clip=(head == "l1"))
    guided = make_guided_apply(APPLY[head], config, encode_fn, velocity_fn)
    chex.clear_trace_counter()  # chex counts by function, across the parametrized heads
    traced = jax.jit(chex.assert_max_traces(n=1)(guided))
    seen = {
        "none": (obs, tokens),
        "vision_only": (obs, jnp.zeros_like(tokens)),
        "language_only": (blind_observation(obs), tokens),
    }
    for variant in MODALITIES:
        _, static = build(variant, head)
        got = traced(PARAMS_C, obs, tokens, rng, jnp.float32(2.0), modality=modality_mask(variant))
        # one compiled program (traced params, another program than the static variant's with
        # its params as constants: equal up to float rounding) ...
        np.testing.assert_allclose(got, static(obs, tokens, rng, jnp.float32(2.0)), atol=ATOL)
        # ... whose masked inputs are exactly the variant's: selected, not scaled
        o, t = jax.jit(apply_modality)(obs, tokens, modality_mask(variant))
        chex.assert_trees_all_equal((o, t), seen[variant])
    with pytest.raises(ValueError, match="single-branch variant"):
        modality_mask("tf")
    two = make_guided_apply(APPLY[head], GuidanceConfig(variant="tf", head=head, flow_steps=K))
    with pytest.raises(ValueError, match="drop modality"):
        two(PARAMS_C, obs, tokens, rng, 2.0, modality=modality_mask("none"))


def test_progress_schedule_inside_policy_and_clip():
    obs, tokens, rng = make_inputs()
    a_c, a_u = branches("tf", "l1", obs, tokens, rng)
    _, policy = build("tf", "l1", schedule="linear")
    progress = jnp.array([0.0, 0.5, 1.0], jnp.float32)
    sched = ScheduleParams.create(omega_start=1.0)
    out = policy(obs, tokens, rng, jnp.float32(3.0), progress, None, sched)
    w = jnp.array([1.0, 2.0, 3.0]).reshape(-1, 1, 1)
    np.testing.assert_allclose(out, jnp.clip(a_u + w * (a_c - a_u), -1, 1), atol=ATOL, rtol=0)
    big = policy(obs, tokens, rng, jnp.float32(50.0), jnp.ones(B), None, sched)
    assert float(jnp.abs(big).max()) <= 1.0
    assert float(jnp.abs(a_u + 50.0 * (a_c - a_u)).max()) > 1.0  # clip was needed


def test_cag_mix_identities():
    k_u, k_c = jax.random.split(jax.random.PRNGKey(3))
    # action dimensions of different magnitudes: where a_u + (a_c - a_u) rounds away from a_c
    a_u = jax.random.normal(k_u, (64, 8, 7)) * jnp.logspace(-4, 0, 7)
    a_c = jax.random.normal(k_c, (64, 8, 7))
    mix = jax.jit(cag_mix)  # traced omega, as in the rollouts
    # both ends are exact, bit for bit (omega = 1 is the conditional policy, 0 the prior)
    np.testing.assert_array_equal(mix(a_u, a_c, jnp.float32(0.0)), a_u)
    np.testing.assert_array_equal(mix(a_u, a_c, jnp.float32(1.0)), a_c)
    np.testing.assert_allclose(mix(a_u, a_c, jnp.float32(2.0)), 2 * a_c - a_u, atol=ATOL)
    np.testing.assert_allclose(
        mix(a_u, a_c, jnp.float32(0.3)), a_u + 0.3 * (a_c - a_u), atol=ATOL
    )  # Eq. 3's form
    per_row = mix(a_u, a_c, jnp.tile(jnp.array([0.0, 1.0]), 32))
    np.testing.assert_array_equal(per_row[0::2], a_u[0::2])
    np.testing.assert_array_equal(per_row[1::2], a_c[1::2])


def test_schedule_values():
    omega = jnp.float32(3.0)
    p = jnp.array([0.0, 0.5, 1.0, 1.5], jnp.float32)
    sp = ScheduleParams.create(omega_start=1.0)
    rev = ScheduleParams.create(omega_start=1.0, reverse=True)
    np.testing.assert_allclose(schedule_omega("linear", omega, progress=p, params=sp), [1, 2, 3, 3])
    np.testing.assert_allclose(
        schedule_omega("linear", omega, progress=p, params=rev), [3, 2, 1, 1]
    )
    np.testing.assert_allclose(
        schedule_omega("cosine", omega, progress=p, params=sp), [1, 2, 3, 3], atol=1e-6
    )
    q = schedule_omega("cosine", omega, progress=jnp.float32(0.25), params=sp)
    np.testing.assert_allclose(q, 1 + 2 * (1 - np.cos(np.pi / 4)) / 2, atol=1e-6)
    touched = jnp.array([False, True])
    np.testing.assert_allclose(
        schedule_omega("after_first_contact", omega, touched=touched), [1, 3]
    )
    np.testing.assert_allclose(
        schedule_omega("after_first_contact", omega, touched=touched, params=rev), [3, 1]
    )
    t = jnp.array([0.0, 0.25])
    np.testing.assert_allclose(schedule_omega("denoise_linear", omega, flow_time=t), [1, 1.5])
    per_trial = jnp.array([0.0, 2.0], jnp.float32)
    np.testing.assert_array_equal(schedule_omega("constant", per_trial), per_trial)


def test_errors_name_the_problem_and_the_fix():
    with pytest.raises(ValueError, match="Did you mean 'tf'"):
        GuidanceConfig(variant="tff")
    with pytest.raises(ValueError, match="Did you mean 'cosine'"):
        GuidanceConfig(schedule="cosin")
    with pytest.raises(ValueError, match="Did you mean 'velocity'"):
        GuidanceConfig(head="flow", flow_mode="velocty")
    with pytest.raises(ValueError, match="flow_mode='velocity'"):
        GuidanceConfig(variant="tf", head="l1", schedule="denoise_linear")
    with pytest.raises(ValueError, match="needs params_uncond"):
        guidance_params(GuidanceConfig(variant="va"), PARAMS_C)
    with pytest.raises(ValueError, match="drop params_uncond"):
        guidance_params(GuidanceConfig(variant="tf"), PARAMS_C, PARAMS_U)
    with pytest.raises(ValueError, match="encode_fn and velocity_fn"):
        make_guided_apply(flow_apply, GuidanceConfig(head="flow", flow_mode="velocity"))
    with pytest.raises(ValueError, match="needs the 'progress' input"):
        schedule_omega("linear", 2.0)
    bad = {"w": jnp.zeros((3, 2))}
    with pytest.raises(ValueError, match=r"\['w'\] differs"):
        stack_params({"w": jnp.zeros((3, 3))}, bad)
    with pytest.raises(ValueError, match="different pytree structures"):
        stack_params({"w": jnp.zeros(3)}, {"v": jnp.zeros(3)})
    obs, tokens, rng = make_inputs()
    _, policy = build("tf", "l1")
    with pytest.raises(ValueError, match="omega must be a scalar or f32"):
        policy(obs, tokens, rng, jnp.ones((2,), jnp.float32))


def test_stack_params_layout():
    stacked = stack_params(PARAMS_C, PARAMS_U)
    leaf_c = jax.tree.leaves(PARAMS_C)[0]
    leaf_s = jax.tree.leaves(stacked)[0]
    assert leaf_s.shape == (2, *leaf_c.shape)
    np.testing.assert_array_equal(leaf_s[0], leaf_c)
    np.testing.assert_array_equal(leaf_s[1], jax.tree.leaves(PARAMS_U)[0])
