"""The MuJoCo Warp physics of the env (`Env(scene, impl="warp")`).

Without warp-lang (CI) only the backend-independent parts run: which bodies carry touch sensors,
and the errors for a bad `impl` / a missing warp-lang. With it (`pip install warp-lang==1.18.0`;
on CPU Warp compiles its kernels with its bundled clang), the touch sensors are checked against
the JAX backend's contact accessor on the states of expert trajectories, and a Warp expert
rollout against the JAX one.
"""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_cf.env import warp_backend as W
from mjx_cf.env.env import Env
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

HAS_WARP = importlib.util.find_spec("warp") is not None
SUITE = get_suite("libero_cf_spatial")
needs_warp = pytest.mark.skipif(not HAS_WARP, reason="warp-lang is not installed")


@pytest.fixture(scope="module")
def scene():
    return C.build_scene(C.merge_keys([C.bucket_key(t) for t in SUITE])[0])


def test_touch_bodies_cover_every_touch_geom(scene):
    bodies, targets = W.touch_bodies(scene)
    m = scene.mj_model
    owned = np.nonzero(scene.geom_owner >= 0)[0]
    want = {(int(m.geom_bodyid[g]), int(scene.geom_owner[g])) for g in owned}
    assert set(zip(bodies.tolist(), targets.tolist(), strict=True)) == want
    assert set(targets.tolist()) == set(range(scene.num_targets))


def test_bad_impl_is_refused(scene):
    with pytest.raises(ValueError, match="'jax' or 'warp'"):
        Env(scene, impl="cuda")


@pytest.mark.skipif(HAS_WARP, reason="warp-lang is installed")
def test_warp_without_warp_lang_names_the_fix(scene):
    with pytest.raises(W.WarpUnavailableError, match="pip install warp-lang"):
        Env(scene, impl="warp", warp_worlds=4)


@needs_warp
def test_warp_needs_a_batch_size(scene):
    with pytest.raises(ValueError, match="warp_worlds"):
        Env(scene, impl="warp")


@pytest.fixture(scope="module")
def expert_states(scene):
    from mjx_cf.evaluate.check import expert_trajectories

    tasks = [SUITE[0], SUITE[6]]
    metrics, qp, qv, ti, params = expert_trajectories(scene, tasks, 1, 0, snapshot_every=10)
    n_snap = qp.shape[1]
    rows = np.repeat(ti, n_snap)
    return (
        jax.tree.map(lambda x: np.asarray(x)[rows], params),
        qp.reshape(-1, qp.shape[-1]),
        qv.reshape(-1, qv.shape[-1]),
        metrics,
    )


@needs_warp
def test_touch_sensors_equal_the_jax_accessor(scene, expert_states):
    tp, qp, qv, _ = expert_states
    jenv = Env(scene)
    wenv = Env(scene, impl="warp", warp_worlds=qp.shape[0])

    def flags(t, q, v):
        m = C.task_model(scene, t)
        d = mjx.forward(m, mjx.make_data(m).replace(qpos=q, qvel=v))
        wd = wenv._warp.from_jax(wenv._warp.task_model(t), d)
        return jenv._touch(d), wenv._touch(wd)

    fj, fw = jax.device_get(jax.jit(jax.vmap(flags))(tp, jnp.asarray(qp), jnp.asarray(qv)))
    assert fj.sum() > 10  # the trajectories do touch things
    np.testing.assert_array_equal(fw, fj)


@needs_warp
def test_warp_expert_rollout_matches_jax(scene, expert_states):
    from mjx_cf.evaluate.check import expert_trajectories

    *_, jm = expert_states
    wm, *_ = expert_trajectories(scene, [SUITE[0], SUITE[6]], 1, 0, snapshot_every=10, impl="warp")
    np.testing.assert_array_equal(wm.faithful_success, jm.faithful_success)
    np.testing.assert_array_equal(wm.first_touched, jm.first_touched)


def test_evaluator_on_warp_needs_a_chunk_size(scene):
    """The sweep's Evaluator sizes Warp's contact pool for one chunk: without one it says so
    (before it needs warp-lang)."""
    from mjx_cf.evaluate.rollout import RolloutConfig
    from mjx_cf.evaluate.runner import Evaluator, make_trials

    (batch,) = make_trials(SUITE[:1], 1, (1.0,))
    with pytest.raises(ValueError, match="pass chunk_size"):
        Evaluator(batch, RolloutConfig(max_steps=4), None, impl="warp")
    with pytest.raises(ValueError, match="runs on one device"):
        Evaluator(batch, RolloutConfig(max_steps=4), None, impl="warp", num_devices=2, chunk_size=4)


@needs_warp
def test_warp_spins_a_free_object_like_c_mujoco(scene):
    """A bowl (anisotropic inertia) tumbling in the air at ~12 rad/s keeps its rotational energy
    over one control step on Warp, as in C MuJoCo. With Warp's own implicit free-body step (off in
    `warp_backend.put_model`) it changed by 4% here, and in a sweep trial a knocked-over bowl went
    from 12.5 to 275 rad/s within one control step, then NaN."""
    from mjx_cf.grounding.parity import host_model

    host = jax.tree.map(np.asarray, C.task_params(scene, SUITE[14], 14))
    task = jax.tree.map(jnp.asarray, host)
    k = 1  # the bowl's slot in this task (0.095 x 0.095 x 0.05, five boxes)
    body = scene.slot_body[k]
    assert not np.allclose(*host.body_inertia[body][[0, 2]])  # not isotropic
    m = host_model(scene, host)
    d = mujoco.MjData(m)
    for s in range(scene.num_slots):  # every object 0.6 m up and apart, the gripper away
        adr = scene.slot_qpos[s]
        d.qpos[adr : adr + 7] = [0.3 * s - 0.6, 0.35, 0.6, 1, 0, 0, 0]
    dof = m.jnt_dofadr[m.body_jntadr[body]]
    d.qvel[dof + 3 : dof + 6] = [-9.26, 2.52, 8.0]  # body-frame angular velocity
    q0, v0 = d.qpos.copy(), d.qvel.copy()
    for _ in range(C.SUBSTEPS):
        mujoco.mj_step(m, d)

    wenv = Env(scene, impl="warp", warp_worlds=1)

    def run(_):
        jm = C.task_model(scene, task)
        jd = mjx.forward(jm, mjx.make_data(jm).replace(qpos=jnp.asarray(q0), qvel=jnp.asarray(v0)))
        wm = wenv._warp.task_model(task)
        wd = wenv._warp.from_jax(wm, jd)
        wd, _ = jax.lax.scan(lambda x, _: (mjx.step(wm, x), None), wd, None, length=C.SUBSTEPS)
        return wd.qvel

    wv = np.asarray(jax.jit(jax.vmap(run))(jnp.zeros(1))[0])
    inertia = host.body_inertia[body]
    energy = lambda w: float(np.sum(inertia * w**2))  # noqa: E731
    e0 = energy(v0[dof + 3 : dof + 6])
    assert abs(energy(d.qvel[dof + 3 : dof + 6]) / e0 - 1) < 1e-2  # C MuJoCo keeps it
    assert abs(energy(wv[dof + 3 : dof + 6]) / e0 - 1) < 1e-2
    np.testing.assert_allclose(wv[dof : dof + 6], d.qvel[dof : dof + 6], atol=0.05)


def test_graph_mode_names(monkeypatch):
    """Warp's graph mode: "auto" leaves MJX's choice; a bad name, given or from the environment
    variable, names the variable and the choices (before warp-lang is needed)."""
    monkeypatch.delenv(W.GRAPH_MODE_ENV, raising=False)
    assert W.graph_mode("auto") is None
    if jax.default_backend() == "cpu":
        assert W.graph_mode() is None  # MJX's CPU choice
        assert W.graph_mode_name() == "auto"  # what results record, without warp-lang
        from mjx_cf.metrics.io import describe_device

        assert describe_device("warp")["warp_graph_mode"] == "auto"
        assert "warp_graph_mode" not in describe_device("jax")
        monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.3")  # recorded as it is
        assert describe_device("warp")["xla_gpu_memory"]["XLA_PYTHON_CLIENT_MEM_FRACTION"] == "0.3"
        assert "xla_gpu_memory" not in describe_device("jax")
        with pytest.raises(ValueError, match="on a CPU use auto or none"):
            W.graph_mode_name("warp")
    assert W.graph_mode_name("None ") == "none"
    with pytest.raises(ValueError, match="use one of auto, none, warp"):
        W.graph_mode("graphs")
    monkeypatch.setenv(W.GRAPH_MODE_ENV, "Bogus")
    with pytest.raises(ValueError, match=W.GRAPH_MODE_ENV):
        W.graph_mode()
    monkeypatch.setenv(W.GRAPH_MODE_ENV, "AUTO")
    assert W.graph_mode() is None


def test_no_compile_beside_a_warp_run_on_a_gpu(monkeypatch):
    """Compiles may run beside a chunk except for Warp on a GPU under a graph-capturing mode
    (Warp's capture fails beside XLA's compiles): the JAX backend anywhere, Warp on a CPU, and
    Warp on a GPU with graph mode "none" may overlap them; Warp on a GPU in its default mode
    and in "auto" (MJX's choice) may not."""
    monkeypatch.delenv(W.GRAPH_MODE_ENV, raising=False)
    assert W.compiles_may_overlap_runs("jax")
    if jax.default_backend() == "cpu":
        assert W.compiles_may_overlap_runs("warp")
    monkeypatch.setattr(W.jax, "default_backend", lambda: "gpu")
    assert W.compiles_may_overlap_runs("jax")
    assert not W.compiles_may_overlap_runs("warp")
    monkeypatch.setenv(W.GRAPH_MODE_ENV, "auto")
    assert not W.compiles_may_overlap_runs("warp")
    monkeypatch.setenv(W.GRAPH_MODE_ENV, "none")
    assert W.compiles_may_overlap_runs("warp")


@needs_warp
def test_warp_graph_mode_reaches_the_model(scene, monkeypatch):
    """`put_model`'s graph mode lands in the Warp model and the model steps (finite states); a
    graph-capturing mode on a CPU is refused up front (Warp's CPU FFI would fail at run time).
    On a CPU Warp's callback runs its kernels directly in modes none and auto alike, so what
    graph capture does on a GPU is not tested here (benchmarks/README.md, *Physics backends*)."""
    import warp as wp

    monkeypatch.delenv(W.GRAPH_MODE_ENV, raising=False)
    m = W.put_model(scene.mj_model, "none")
    assert m.opt._impl.graph_mode == wp.JaxCallableGraphMode.NONE

    def run(q):
        d = mjx.make_data(scene.mj_model, impl="warp", naconmax=2 * 220, njmax=1100)
        d = mjx.forward(m, d.replace(qpos=q))
        d, _ = jax.lax.scan(lambda x, _: (mjx.step(m, x), None), d, None, length=5)
        return d.qpos

    q0 = jnp.tile(jnp.asarray(scene.mj_model.qpos0)[None], (2, 1))
    assert np.all(np.isfinite(np.asarray(jax.jit(jax.vmap(run))(q0))))
    if jax.default_backend() == "cpu":
        with pytest.raises(ValueError, match="on a CPU use auto or none"):
            W.put_model(scene.mj_model, "warp")


def test_gc_paused_restores_the_collector():
    """Warp programs run with the cyclic collector paused; it comes back after, also when the
    call raises, and stays off if it was off; the JAX backend's calls are left alone."""
    import gc

    assert gc.isenabled()
    with W.gc_paused("jax"):
        assert gc.isenabled()
    with W.gc_paused("warp"):
        assert not gc.isenabled()
    assert gc.isenabled()
    with pytest.raises(RuntimeError, match="boom"), W.gc_paused("warp"):
        raise RuntimeError("boom")
    assert gc.isenabled()
    gc.disable()
    try:
        with W.gc_paused("warp"):
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def _fresh_python(code: str, **env: str) -> list[str]:
    """Runs `code` in a new interpreter (JAX not started yet) without the user's XLA memory
    variables, plus `env`; returns its printed lines."""
    import os
    import subprocess
    import sys

    clean = {k: v for k, v in os.environ.items() if k not in W.XLA_MEMORY_ENV}
    out = subprocess.run(
        [sys.executable, "-c", code], env={**clean, **env}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-3:]  # (mjx prints whether it found Warp first)


def test_warp_runs_turn_jax_gpu_preallocation_off_before_jax_starts():
    """`--impl warp` turns JAX's 75% preallocation off (Warp's CUDA graphs ran out of memory at
    16k trials on an H100 beside it) in `check_impl`, which the CLIs call before anything starts
    JAX: importing the CLIs starts nothing; a user's setting is kept; once JAX has started the
    variable would do nothing, so it is not set and the record says so."""
    probe = (
        "import os\n"
        "from jax._src import xla_bridge\n"
        "import mjx_cf.sweep, mjx_cf.reproduce.__main__, mjx_cf.scenes.__main__\n"
        "import benchmarks.env_throughput, benchmarks.suite_throughput, benchmarks.physics_backends\n"
        "from mjx_cf import sweep_args\n"
        "from mjx_cf.env import warp_backend as W\n"
        "{before}\n"
        "print(xla_bridge.backends_are_initialized())\n"
        "try:\n"
        "    sweep_args.check_impl('warp')\n"
        "except sweep_args.SweepArgError:\n"
        "    pass  # no warp-lang here: the memory setting comes first all the same\n"
        "print(os.environ.get('XLA_PYTHON_CLIENT_PREALLOCATE'))\n"
        "print(W.share_gpu_memory())\n"
    )
    assert _fresh_python(probe.format(before="")) == ["False", "false", "preallocation off"]
    assert _fresh_python(probe.format(before=""), XLA_PYTHON_CLIENT_MEM_FRACTION="0.4") == [
        "False",
        "None",
        "user: XLA_PYTHON_CLIENT_MEM_FRACTION=0.4",
    ]
    late = _fresh_python(probe.format(before="import jax; jax.devices()"))
    assert late == ["True", "None", "JAX already started (its default applies)"]
