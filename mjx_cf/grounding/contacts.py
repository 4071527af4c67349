"""The one accessor that owns raw contact access.

Reads which touch targets (object slots, articulated fixture parts, fixtures) are in contact with a
finger, from MJX's contact arrays. Geom ids were resolved to touch-target indices when the scene
was compiled (`Scene.geom_owner`), so this is a gather and a segment-max on device.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

# A contact slot is active iff its distance is below this (MJX pads with dist >= 0 slots).
CONTACT_DIST = 0.0


class ContactBackendError(RuntimeError):
    """The contact arrays of this backend cannot be read (never return a silent False)."""


def raw_contacts(data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """(geom pairs i32[C, 2], dist f32[C]) of MJX's fixed-size contact buffer.

    Raises:
      ContactBackendError: the data is not from the MJX JAX backend.
    """
    impl = getattr(data, "_impl", None)
    contact = getattr(impl, "contact", None)
    if contact is None or not hasattr(contact, "geom") or not hasattr(contact, "dist"):
        raise ContactBackendError(
            f"cannot read contacts from {type(impl).__name__}: mjx_cf reads data._impl.contact of the MJX "
            "JAX backend; build the model with mjx.put_model(..., impl='jax')"
        )
    return contact.geom, contact.dist


def finger_touch(
    data: mjx.Data, geom_owner: np.ndarray, finger_geoms: np.ndarray, num_targets: int
) -> jax.Array:
    """bool[num_targets]: which touch targets a finger is in contact with now.

    Args:
      data: MJX data after a forward pass (before the first forward every slot reads geom -1, dist 0:
        nothing is in contact).
      geom_owner: i32[ngeom] touch-target index of each geom, -1 for none (static).
      finger_geoms: i32[2] the finger geoms (static).
      num_targets: number of touch targets (static).
    """
    geom, dist = raw_contacts(data)
    owner = jnp.asarray(geom_owner)
    g0, g1 = geom[:, 0], geom[:, 1]
    active = dist < CONTACT_DIST
    fingers = jnp.asarray(finger_geoms)
    f0 = jnp.isin(g0, fingers)
    f1 = jnp.isin(g1, fingers)
    other = jnp.where(f0, g1, g0)
    tgt = jnp.where(other >= 0, owner[jnp.clip(other, 0)], -1)
    hit = active & (f0 | f1) & (tgt >= 0)
    return jnp.zeros(num_targets, bool).at[jnp.where(hit, tgt, num_targets)].set(True, mode="drop")


def finger_touch_per_finger(data: mjx.Data, geom_owner, finger_geoms, num_targets) -> jax.Array:
    """bool[2, num_targets]: contacts of each finger separately (used to detect a grasp)."""
    geom, dist = raw_contacts(data)
    owner = jnp.asarray(geom_owner)
    active = dist < CONTACT_DIST
    rows = []
    for f in np.asarray(finger_geoms):
        f0 = geom[:, 0] == f
        f1 = geom[:, 1] == f
        other = jnp.where(f0, geom[:, 1], geom[:, 0])
        tgt = jnp.where(other >= 0, owner[jnp.clip(other, 0)], -1)
        hit = active & (f0 | f1) & (tgt >= 0)
        rows.append(
            jnp.zeros(num_targets, bool).at[jnp.where(hit, tgt, num_targets)].set(True, mode="drop")
        )
    return jnp.stack(rows)


def finger_touch_c(
    mj_model: mujoco.MjModel, mj_data: mujoco.MjData, geom_owner, finger_geoms, num_targets
) -> np.ndarray:
    """The same flags from C MuJoCo's contact list (the reference the MJX accessor is checked against)."""
    out = np.zeros(num_targets, bool)
    fingers = set(int(g) for g in finger_geoms)
    for c in mj_data.contact[: mj_data.ncon]:
        g0, g1 = int(c.geom[0]), int(c.geom[1])
        if c.dist >= CONTACT_DIST:
            continue
        if g0 in fingers or g1 in fingers:
            other = g1 if g0 in fingers else g0
            if geom_owner[other] >= 0:
                out[geom_owner[other]] = True
    return out
