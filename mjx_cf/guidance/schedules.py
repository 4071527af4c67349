"""Guidance-scale schedules: omega as a function of episode progress, flow time or contact.

A schedule is selected by name (static: it decides the computation); its parameters, the swept
omega included, are traced arrays, so changing them never recompiles.

Every non-constant schedule is a ramp between two values with a gate ``s`` in [0, 1]::

    omega_eff = omega_start + (omega - omega_start) * s

so it starts at ``omega_start`` (default 1.0: the plain conditional policy, no guidance) and
reaches the swept ``omega`` when ``s = 1``. With ``reverse=True`` the gate is flipped
(``s -> 1 - s``): strong guidance first, decaying to ``omega_start``.

============================  ================================================================
name                          gate ``s``
============================  ================================================================
``constant``                  none: ``omega_eff = omega`` exactly (``omega_start``, ``reverse``
                              ignored)
``linear``                    episode progress ``p`` clipped to [0, 1]
``cosine``                    ``(1 - cos(pi * p)) / 2`` (slow start and end)
``denoise_linear``            flow time ``t`` in [0, 1) of the Euler step; only meaningful when
                              velocities are mixed (``head='flow'``, ``flow_mode='velocity'``)
``after_first_contact``       ``touched`` (bool per trial): ``omega_start`` until the gripper has
                              touched an object, ``omega`` afterwards (reverse: guide until the
                              first contact, then ``omega_start``)
============================  ================================================================
"""

from __future__ import annotations

import difflib

import jax
import jax.numpy as jnp
from flax import struct

SCHEDULES: tuple[str, ...] = (
    "constant",
    "linear",
    "cosine",
    "denoise_linear",
    "after_first_contact",
)
# Schedules whose gate is the flow time of the Euler step (velocity mixing only).
FLOW_TIME_SCHEDULES: tuple[str, ...] = ("denoise_linear",)


@struct.dataclass
class ScheduleParams:
    """Traced schedule parameters (a pytree; every field is an array, never static).

    Attributes:
        omega_start: f32[] or f32[B]; the value the ramp starts from (1.0 = no guidance).
        reverse: bool[] or bool[B]; flip the ramp (start at omega, end at omega_start).
    """

    omega_start: jax.Array
    reverse: jax.Array

    @classmethod
    def create(cls, omega_start=1.0, reverse=False) -> ScheduleParams:
        """Builds parameters as concrete f32 / bool arrays (same avals every call, no retrace)."""
        return cls(
            omega_start=jnp.asarray(omega_start, jnp.float32),
            reverse=jnp.asarray(reverse, jnp.bool_),
        )


def check_schedule(name: str) -> str:
    """Returns ``name`` if it is a known schedule, else raises with a close-match suggestion.

    Raises:
        ValueError: unknown schedule name.
    """
    if name in SCHEDULES:
        return name
    close = difflib.get_close_matches(str(name), SCHEDULES, n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ValueError(
        f"Unknown guidance schedule {name!r}.{hint} Choose one of: {', '.join(SCHEDULES)}."
    )


def schedule_omega(
    name: str,
    omega: jax.Array,
    *,
    progress: jax.Array | None = None,
    touched: jax.Array | None = None,
    flow_time: jax.Array | None = None,
    params: ScheduleParams | None = None,
) -> jax.Array:
    """Effective guidance scale per trial.

    Args:
        name: schedule name (static), one of ``SCHEDULES``.
        omega: f32[] or f32[B], the swept guidance scale (value at the end of the ramp).
        progress: f32[B] (or f32[]) episode progress in [0, 1]; needed by ``linear``/``cosine``.
        touched: bool[B] (or bool[]) first-contact latch; needed by ``after_first_contact``.
        flow_time: f32[B] (or f32[]) flow time of the Euler step; needed by ``denoise_linear``.
        params: traced ``ScheduleParams``; defaults to ``omega_start=1``, ``reverse=False``.

    Returns:
        f32 array broadcast from ``omega`` and the inputs used (f32[B] for batched inputs).

    Raises:
        ValueError: unknown schedule, or the input the schedule needs is missing.
    """
    check_schedule(name)
    omega = jnp.asarray(omega, jnp.float32)
    if name == "constant":
        return omega
    if params is None:
        params = ScheduleParams.create()
    gate_inputs = {
        "linear": ("progress", progress),
        "cosine": ("progress", progress),
        "denoise_linear": ("flow_time", flow_time),
        "after_first_contact": ("touched", touched),
    }
    arg_name, value = gate_inputs[name]
    if value is None:
        raise ValueError(
            f"Schedule {name!r} needs the {arg_name!r} input; pass {arg_name}=... "
            "(a per-trial array) or use schedule='constant'."
        )
    if name == "linear":
        s = jnp.clip(jnp.asarray(value, jnp.float32), 0.0, 1.0)
    elif name == "cosine":
        p = jnp.clip(jnp.asarray(value, jnp.float32), 0.0, 1.0)
        s = 0.5 * (1.0 - jnp.cos(jnp.pi * p))
    elif name == "denoise_linear":
        s = jnp.clip(jnp.asarray(value, jnp.float32), 0.0, 1.0)
    else:  # after_first_contact
        s = jnp.asarray(value, jnp.bool_).astype(jnp.float32)
    s = jnp.where(jnp.asarray(params.reverse, jnp.bool_), 1.0 - s, s)
    start = jnp.asarray(params.omega_start, jnp.float32)
    return start + (omega - start) * s
