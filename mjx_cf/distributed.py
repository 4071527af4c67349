"""Multi-process JAX: start-up, host arrays in, host arrays out, and which process writes.

Every process of a run executes the same program on the same host inputs (same arguments, same
seeds). Once `initialize` has run, `jax.devices()` lists every process's devices, so a mesh over
them spans the run; each process feeds its own devices' slices of the (identical) host arrays
(`to_global`) and gets every trial's result back (`to_host`). Only the primary process (index 0)
writes files. With one process (no `initialize`) these functions are the single-process path:
`to_global` lays the host array out over the local devices and `to_host` copies it back.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Sharding

AUTO = "auto"


def initialize(
    coordinator: str | None, num_processes: int | None = None, process_id: int | None = None
) -> None:
    """Starts distributed JAX; call it before any other JAX use (device query or computation).

    Args:
        coordinator: ``"HOST:PORT"`` of process 0's coordinator service (the same on every
            process), ``"auto"`` to read the cluster (SLURM, Open MPI, ...) from the environment,
            or None: one process, nothing to do.
        num_processes: the number of processes (required with ``HOST:PORT``).
        process_id: this process's index in ``range(num_processes)`` (required with ``HOST:PORT``).

    Raises:
        ValueError: num_processes / process_id without a coordinator (and jax.distributed's own
            checks: a process id outside ``range(num_processes)``, ...).
    """
    if coordinator is None:
        if num_processes is not None or process_id is not None:
            raise ValueError("num_processes / process_id need a coordinator address")
        return
    # collectives between CPU processes (gathering results) need gloo: jax 0.11.2's default, set
    # here so that a changed default cannot turn a CPU run into an error at the first gather
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        None if coordinator == AUTO else coordinator, num_processes, process_id
    )


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0; always, with one process)."""
    return not jax.distributed.is_initialized() or jax.process_index() == 0


def to_global(x: np.ndarray, sharding: Sharding) -> jax.Array:
    """One array laid out by `sharding` (over every process's devices) from the host array `x`,
    which every process holds in full: each process fills its own devices' slices."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def to_host(tree):
    """Host numpy copies of a pytree of (possibly multi-process) arrays: the whole arrays, on
    every process (a collective: every process must call it)."""
    return multihost_utils.process_allgather(tree, tiled=True)


def all_ok(ok: bool) -> bool:
    """Whether `ok` holds on every process (a collective: every process must call it), so that all
    of them stop, or none, when one of them finds a problem."""
    if not jax.distributed.is_initialized():
        return bool(ok)
    return bool(np.all(multihost_utils.process_allgather(np.asarray(ok, np.int32))))


def broadcast(x: np.ndarray) -> np.ndarray:
    """The primary process's `x` on every process (same shape and dtype everywhere; a collective)."""
    if not jax.distributed.is_initialized():
        return np.asarray(x)
    return np.asarray(multihost_utils.broadcast_one_to_all(np.asarray(x)))
