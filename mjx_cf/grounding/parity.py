"""Touch flags of the MJX accessor checked against C MuJoCo's contact list on the same states.

For each sampled state (qpos, qvel of one trial, with that trial's task geometry) both engines
run a forward pass: `mjx.forward` and `mujoco.mj_forward` on a host model carrying the same
per-task geom sizes, offsets and masses; the touch flags from `contacts.finger_touch` and
`contacts.finger_touch_c` are compared target by target.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_cf.grounding import contacts
from mjx_cf.scenes.compile import Scene, TaskParams, task_model


@dataclasses.dataclass(frozen=True)
class Agreement:
    states: int
    agree: int  # states whose flags agree on every target
    flags: int  # target flags compared
    flag_agree: int
    mjx_touches: int
    c_touches: int

    @property
    def rate(self) -> float:
        return self.agree / max(self.states, 1)


def host_model(scene: Scene, task: TaskParams) -> mujoco.MjModel:
    """A copy of the bucket's MjModel carrying one task's geometry (numpy TaskParams leaves)."""
    m = scene.mj_model.__copy__()
    m.geom_size[:] = np.asarray(task.geom_size)
    m.geom_pos[:] = np.asarray(task.geom_pos)
    m.geom_rbound[:] = np.asarray(task.geom_rbound)
    m.geom_aabb[:] = np.asarray(task.geom_aabb)
    m.body_mass[:] = np.asarray(task.body_mass)
    m.body_inertia[:] = np.asarray(task.body_inertia)
    m.body_pos[:] = np.asarray(task.body_pos)
    m.body_quat[:] = np.asarray(task.body_quat)
    # C MuJoCo's midphase culls geom pairs with bounding volumes (bvh_aabb) computed when the model
    # was compiled, i.e. for the bucket's nominal geometry: a task's larger object (a mug in a slot
    # compiled for a cookie box) would lose its contacts. MJX has no midphase.
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    # C MuJoCo builds the mass matrix of a "simple" body (a free object) from dof_M0 and divides
    # subtree centres of mass by body_subtreemass, constants computed at compile time for the
    # bucket's nominal masses: left stale, an object of half the nominal mass falls at g / 2.
    # MJX (both backends) computes them from body_mass at run time, so recompute these two. The
    # other mass-derived constants (body/dof_invweight0, which scale contact softness) stay the
    # compiled ones, as in the MJX models.
    fresh = m.__copy__()
    mujoco.mj_setConst(fresh, mujoco.MjData(fresh))
    m.dof_M0[:] = fresh.dof_M0
    m.body_subtreemass[:] = fresh.body_subtreemass
    return m


def touch_agreement(
    scene: Scene, tasks: TaskParams, qpos: np.ndarray, qvel: np.ndarray
) -> Agreement:
    """Compares MJX and C MuJoCo touch flags on N states.

    Args:
      scene: the compiled bucket.
      tasks: TaskParams with a leading axis N (one per state).
      qpos: f32[N, nq], qvel: f32[N, nv].
    """
    nt = scene.num_targets

    def mjx_flags(task, q, v):
        m = task_model(scene, task)
        d = mjx.make_data(m).replace(qpos=q, qvel=v)
        d = mjx.forward(m, d)
        return contacts.finger_touch(d, scene.geom_owner, scene.finger_geoms, nt)

    flags = np.asarray(jax.jit(jax.vmap(mjx_flags))(tasks, jnp.asarray(qpos), jnp.asarray(qvel)))
    host_tasks = jax.tree.map(np.asarray, tasks)
    agree = flag_agree = mt = ct = 0
    models: dict[int, mujoco.MjModel] = {}
    for i in range(qpos.shape[0]):
        tid = int(host_tasks.task_id[i])
        if tid not in models:
            models[tid] = host_model(scene, jax.tree.map(lambda x, i=i: x[i], host_tasks))
        m = models[tid]
        d = mujoco.MjData(m)
        d.qpos[:] = qpos[i]
        d.qvel[:] = qvel[i]
        mujoco.mj_forward(m, d)
        c = contacts.finger_touch_c(m, d, scene.geom_owner, scene.finger_geoms, nt)
        agree += int(np.array_equal(c, flags[i]))
        flag_agree += int((c == flags[i]).sum())
        mt += int(flags[i].sum())
        ct += int(c.sum())
    n = qpos.shape[0]
    return Agreement(n, agree, n * nt, flag_agree, mt, ct)
