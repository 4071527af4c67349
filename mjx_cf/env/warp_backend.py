"""MuJoCo Warp (`mjx.put_model(..., impl="warp")`) as the env's physics: `Env(scene, impl="warp")`.

Everything above the physics is shared with the JAX backend: the reset samples its initial state
with MJX's JAX backend (region placement needs its kinematics, and it is one forward per trial),
then hands the state over to Warp; `step` runs Warp's `mjx.step`; predicates and observations read
`data.xpos` / `data.xmat` / `data.qpos`, which both backends carry.

Two things differ from the JAX backend, both handled here:
- **Touch flags come from contact sensors**, not from the contact buffer. Under `vmap` Warp's
  contacts live in one pool shared by all trials, which a trial cannot read as its own; its
  sensors are per trial. The Warp model is the bucket's MJCF plus one `contact` sensor per
  (finger geom, touch-target body), `data="found"`; `touch_per_finger` maps them onto the same
  touch targets as `grounding.contacts.finger_touch_per_finger` (tested against it).
- **Warp poses the bodies welded to the world (the fixtures) when its data is made, not in
  `forward`**, and a task moves them (batched `body_pos`). `from_jax` hands their poses over from
  the JAX reset's data, and they stay put: nothing moves a welded body.
- **Free objects are integrated like the JAX backend and C MuJoCo's implicitfast**, without
  Warp's extra implicit step for free bodies (`forward.implicit_free_body`, which adds the
  gyroscopic bias derivative): with it, a tumbling object whose inertia is not isotropic (a
  knocked-over bowl) gained rotational energy in free flight, |w| 12.5 -> 275 rad/s within one
  control step, then went NaN, where C MuJoCo from the same state keeps 12.5 (one of the 5 of 30
  CF-Spatial sweep trials that went NaN on this CPU). `put_model` gives Warp an empty free-body list, so free bodies take
  the same path as every other dof (mass matrix minus timestep x damping/actuator derivatives);
  from that state Warp then stays within 3.6e-4 of C MuJoCo over 10 physics steps
  (docs/results/warp_cpu_2026-12-20/free_body_trace.py).

Capacities: Warp's contacts are one pool for all the trials of a vmapped call, sized when its
data is made (inside the vmap, in `from_jax`): `Env(scene, impl="warp", warp_worlds=N)` sizes it
for N trials x the JAX backend's contact slots; each trial gets the JAX backend's constraint rows.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

# poses Warp computes only when its data is made (bodies welded to the world); see the docstring
STATIC_POSE_FIELDS = ("xpos", "xquat", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat")
# the model fields a task replaces (`compile.task_model`'s); Warp holds geom_aabb as [ngeom, 2, 3]
TASK_FIELDS = (
    "geom_size",
    "geom_pos",
    "geom_rbound",
    "geom_aabb",
    "body_mass",
    "body_inertia",
    "body_pos",
    "body_quat",
)


def task_fields(task) -> dict:
    """One trial's model fields in Warp's layout (`compile.task_model`'s fields)."""
    f = {k: getattr(task, k) for k in TASK_FIELDS}
    f["geom_aabb"] = f["geom_aabb"].reshape(-1, 2, 3)
    return f


class WarpUnavailableError(ImportError):
    """warp-lang is not installed (the JAX backend needs nothing more)."""


# How Warp's kernels are launched on a GPU (`mjx.put_model(graph_mode=)`); the CPU keeps MJX's
# choice (JAX). "warp" (MJX's GPU default: Warp captures a CUDA graph per call shape and replays
# it) is mjx_cf's GPU default too. It failed on an H200 on 2026-12-20 (session 19) with "Warp
# error: unknown stream" in `capture_begin` on the second or seventh Warp program of a process:
# Warp registers XLA's stream once per `wp.Stream` wrapper and unregisters it when any wrapper is
# collected. With `gc_paused` keeping collections out of the callbacks, the same programs ran
# clean on an H200 the same day (session 20): the whole LIBERO-CF twice per unit at 10 and at 50
# trials per task (28 unit runs), and four sweeps (16 programs), with no error; whether the pause
# or chance made the difference was not isolated. "none" launches the kernels without a graph
# (121 Python-side launches per physics step on the CF-Spatial bucket): the fallback if the error
# comes back ($MJX_CF_WARP_GRAPH_MODE=none).
GRAPH_MODE_ENV = "MJX_CF_WARP_GRAPH_MODE"
GRAPH_MODES = ("auto", "none", "warp", "warp_staged", "warp_staged_ex")
DEFAULT_GPU_GRAPH_MODE = "warp"


def graph_mode_name(name: str | None = None) -> str:
    """The graph mode `graph_mode` resolves to, as a name (recorded beside Warp results):
    `name`, else $MJX_CF_WARP_GRAPH_MODE, else "warp" on a GPU and "auto" (MJX's choice) on a
    CPU. Needs no warp-lang.

    Raises:
      ValueError: an unknown name, or a graph-capturing mode on a CPU.
    """
    name = (name or os.environ.get(GRAPH_MODE_ENV) or "").strip().lower()
    if name and name not in GRAPH_MODES:
        raise ValueError(
            f"unknown Warp graph mode {name!r} (from {GRAPH_MODE_ENV} or graph_mode=): "
            f"use one of {', '.join(GRAPH_MODES)}"
        )
    on_cpu = jax.default_backend() == "cpu"
    if on_cpu and name.startswith("warp"):
        raise ValueError(
            f"Warp graph mode {name!r} (from {GRAPH_MODE_ENV} or graph_mode=) captures CUDA "
            "graphs and Warp refuses it for CPU calls: on a CPU use auto or none"
        )
    return name or ("auto" if on_cpu else DEFAULT_GPU_GRAPH_MODE)


def graph_mode(name: str | None = None):
    """Warp's graph mode for `put_model` (`graph_mode_name`'s choice); None ("auto") lets MJX
    choose.

    Raises:
      ValueError: an unknown name, or a graph-capturing mode on a CPU.
    """
    name = graph_mode_name(name)
    if name == "auto":
        return None
    import warp as wp

    return getattr(wp.JaxCallableGraphMode, name.upper())


def compiles_may_overlap_runs(impl: str) -> bool:
    """Whether programs may compile in other threads while a chunk runs: not for Warp on a GPU
    under a graph-capturing mode. Warp captures its CUDA graphs in the global capture mode, in
    which any other thread's unsafe CUDA call fails, and XLA's GPU compiles (their autotuning)
    make such calls: with the reproduction's compile-ahead on, the full preset on an H100
    (2026-12-23) failed with CUDA_ERROR_STREAM_CAPTURE_UNSUPPORTED in its first wave, and, in a
    resumed run, with "Warp CUDA error 1: invalid argument" in `wp_memcpy_h2d`; with it off,
    the same run wrote 77 chunks in 20 min without an error. Needs no warp-lang."""
    if impl != "warp" or jax.default_backend() == "cpu":
        return True
    return graph_mode_name() == "none"  # "auto" lets MJX choose, which captures on a GPU


@contextlib.contextmanager
def gc_paused(impl: str = "warp"):
    """Runs what it wraps (a Warp program's call and the wait for its results) with Python's
    cyclic garbage collector paused, after one collection; does nothing for impl != "warp".

    Warp's FFI callback wraps XLA's CUDA stream in a `wp.Stream` per call, which registers the
    stream with Warp, and a collected wrapper unregisters it; if a collection frees an old
    wrapper while a later callback captures a graph on the same stream, Warp reports "unknown
    stream" (how graph modes "warp" / "warp_staged*" failed on an H200, 2026-12-20; see
    `GRAPH_MODE_ENV`). With the collector paused while callbacks run, old wrappers go only in the
    collection before the call (and the runs that failed ran clean). Graph mode "none" captures
    nothing and does not need this.
    """
    if impl != "warp":
        yield
        return
    gc.collect()
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def put_model(mj_model: mujoco.MjModel, graph: str | None = None) -> mjx.Model:
    """`mjx.put_model(mj_model, impl="warp")` with free bodies integrated like C MuJoCo's and the
    JAX backend's implicitfast: no separate implicit free-body step (see the module docstring).
    `graph`: Warp's graph mode (`graph_mode`)."""
    require_warp()
    model = mjx.put_model(mj_model, impl="warp", graph_mode=graph_mode(graph))
    impl = model._impl.replace(body_freeadr=np.zeros(0, model._impl.body_freeadr.dtype))
    return model.replace(_impl=impl)


# JAX reserves 75% of a GPU's memory when its backend starts; Warp allocates its own (the CUDA
# graph it captures per program, its solver's scratch) from what is left. On an H100 (80 GB) the
# CF-Spatial env at 16,384 trials failed in `wp_cuda_graph_create_exec` with "out of memory"
# (2026-12-21), where an H200 (141 GB, so 35 GB left over) ran it (2026-12-20).
XLA_MEMORY_ENV = (
    "XLA_PYTHON_CLIENT_PREALLOCATE",
    "XLA_PYTHON_CLIENT_MEM_FRACTION",
    "XLA_PYTHON_CLIENT_ALLOCATOR",
)


def xla_memory_settings() -> dict[str, str]:
    """The `XLA_MEMORY_ENV` variables set in this process, as the run records them."""
    return {k: os.environ[k] for k in XLA_MEMORY_ENV if k in os.environ}


def share_gpu_memory() -> str:
    """Turns JAX's GPU memory preallocation off (XLA_PYTHON_CLIENT_PREALLOCATE=false), so JAX and
    Warp both allocate what they use from the whole GPU. Needs no warp-lang; does nothing on a
    machine without a GPU beyond setting the variable.

    It takes effect only before JAX's backend starts (the first array or device query), so the
    CLIs call it right after parsing their arguments; a setting of the user's (any of
    `XLA_MEMORY_ENV`) is kept as it is.

    Returns:
      What holds, for the run's record: "preallocation off", "user: NAME=VALUE ...", or "JAX
      already started (its default applies)".
    """
    from jax._src import xla_bridge  # backends_are_initialized has no public spelling

    given = xla_memory_settings()
    if given == {"XLA_PYTHON_CLIENT_PREALLOCATE": "false"}:
        return "preallocation off"  # (also the second call)
    if given:
        return "user: " + " ".join(f"{k}={v}" for k, v in given.items())
    if xla_bridge.backends_are_initialized():
        return "JAX already started (its default applies)"
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    return "preallocation off"


def require_warp() -> None:
    try:
        import warp  # noqa: F401
    except ImportError as e:
        raise WarpUnavailableError(
            "impl='warp' needs MuJoCo Warp's runtime: pip install warp-lang==1.18.0 "
            "(or pip install -e '.[warp]'); impl='jax' needs nothing more"
        ) from e


def touch_bodies(scene) -> tuple[np.ndarray, np.ndarray]:
    """(body ids, their touch-target index): every body owning a touch target's geoms.

    Raises:
      ValueError: a body holds geoms of two touch targets (a body-level sensor would merge them).
    """
    m = scene.mj_model
    bodies, targets = [], []
    for b in range(m.nbody):
        owners = set(int(o) for o in scene.geom_owner[m.geom_bodyid == b]) - {-1}
        if len(owners) > 1:
            raise ValueError(
                f"body {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)!r} of bucket "
                f"{scene.key.name} holds geoms of touch targets {sorted(owners)}: Warp's touch "
                "sensors match whole bodies; give each target its own body"
            )
        if owners:
            bodies.append(b)
            targets.append(owners.pop())
    return np.array(bodies, np.int32), np.array(targets, np.int32)


def sensor_model(scene) -> mujoco.MjModel:
    """The bucket's MjModel with one `found` contact sensor per (finger geom, touch-target body).

    Sensor k*nb + j is finger k against touch body j. Bodies, geoms and joints keep their ids.
    """
    m = scene.mj_model
    spec = mujoco.MjSpec.from_string(scene.xml)
    bodies, _ = touch_bodies(scene)
    for f in scene.finger_geoms:
        gname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(f))
        for b in bodies:
            spec.add_sensor(
                type=mujoco.mjtSensor.mjSENS_CONTACT,
                objtype=mujoco.mjtObj.mjOBJ_GEOM,
                objname=gname,
                reftype=mujoco.mjtObj.mjOBJ_BODY,
                refname=mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)),
                intprm=[1, 0, 1],  # data="found", no reduction, one slot
            )
    out = spec.compile()
    if out.ngeom != m.ngeom or out.nbody != m.nbody or out.nq != m.nq or m.nsensor:
        raise AssertionError("the sensor model must keep the bucket's ids and be its only sensors")
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class WarpPhysics:
    """The Warp model of one bucket (with touch sensors) and its capacities for `worlds` trials."""

    mj_model: mujoco.MjModel  # the bucket's model plus the touch sensors
    model: mjx.Model
    worlds: int  # trials per vmapped call the contact pool is sized for
    contacts_per_world: int
    njmax: int
    sensor_target: np.ndarray  # i32[nb] touch target of each touch body
    num_targets: int

    @classmethod
    def build(cls, scene, worlds: int) -> WarpPhysics:
        require_warp()
        if worlds < 1:
            raise ValueError(
                f"impl='warp' needs the number of trials per vmapped call (warp_worlds), got {worlds}: "
                "Warp's contacts are one pool for the whole batch, sized when its data is made"
            )
        mj = sensor_model(scene)
        jd = mjx.make_data(scene.mjx_model)
        _, targets = touch_bodies(scene)
        return cls(
            mj_model=mj,
            model=put_model(mj),
            worlds=worlds,
            contacts_per_world=int(jd._impl.contact.dist.shape[0]),
            njmax=int(jd._impl.efc_J.shape[0]),
            sensor_target=targets,
            num_targets=scene.num_targets,
        )

    def task_model(self, task) -> mjx.Model:
        return self.model.replace(**task_fields(task))

    def from_jax(self, m: mjx.Model, jd: mjx.Data) -> mjx.Data:
        """One trial's Warp data from a JAX-backend data after its forward; runs Warp's forward.

        Call it inside the vmap over trials: the data is made there, so its contact buffer is one
        pool of `worlds` x the JAX backend's slots for the whole batch (made outside and closed
        over it would be copied per trial, and Warp's kernels would still see one trial's pool).
        """
        d = mjx.make_data(
            self.mj_model,
            impl="warp",
            naconmax=self.worlds * self.contacts_per_world,
            njmax=self.njmax,
        )
        d = d.replace(
            qpos=jd.qpos,
            qvel=jd.qvel,
            ctrl=jd.ctrl,
            act=jd.act,
            time=jd.time,
            **{k: getattr(jd, k) for k in STATIC_POSE_FIELDS},
        )
        return mjx.forward(m, d)

    @staticmethod
    def keep_finite(new: mjx.Data, old: mjx.Data, bad: jax.Array) -> mjx.Data:
        """`old`'s state where `bad` (a NaN physics state), per trial; the batch's contact pool
        and constraint rows are left as they are (replacing them per trial would split the pool)."""
        fields = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time", "xpos", "xquat", "xmat")
        return new.replace(**{k: jnp.where(bad, getattr(old, k), getattr(new, k)) for k in fields})

    def touch_per_finger(self, data: mjx.Data) -> jax.Array:
        """bool[2, num_targets]: which touch targets each finger is in contact with now."""
        found = (data.sensordata.reshape(2, -1) > 0).astype(jnp.int32)
        tgt = jnp.asarray(self.sensor_target)  # several bodies may make one target (a fixture)
        return jnp.zeros((2, self.num_targets), jnp.int32).at[:, tgt].max(found) > 0
