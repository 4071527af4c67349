"""Batched evaluation: trials x tasks x omega, vmapped once, one jit per (bucket, protocol).

The flat batch of trials is processed in fixed-size chunks (the last one padded), so a whole
suite compiles once per topology bucket and a run can stop and resume between chunks. Trials are
sharded over every visible device with `jax.sharding` (a 1-D mesh named "trials"); on one device
that is a no-op. Run as several processes (`mjx_cf.distributed.initialize`), the mesh spans every
process's devices: each process passes the same host inputs and gets every trial's metrics back.
Trial seeds depend only on (seed, task index in its suite, trial number), never on omega or the
chunking, so every omega of a sweep sees the same initial states and the same policy noise
(paired comparisons), and a trial's result is independent of the batch it ran in.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_cf import distributed
from mjx_cf.env import warp_backend
from mjx_cf.env.env import Env
from mjx_cf.evaluate.rollout import RolloutConfig, make_expert_rollout, make_rollout
from mjx_cf.policies.tokenizer import VOCAB_SIZE, tokenize_batch
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes.registry import TaskSpec

# the vmap axis over a chunk's trials (the early-exit loop reduces its predicate over it)
TRIALS_AXIS = "trials"


@dataclasses.dataclass(frozen=True)
class TrialBatch:
    """Host-side description of a flat batch of trials of one bucket."""

    scene: sc_compile.Scene
    tasks: tuple[TaskSpec, ...]
    params: sc_compile.TaskParams  # stacked over the bucket's tasks (device arrays)
    tokens: np.ndarray  # i32[num_tasks, L] at the tokenizer's default length
    task_index: np.ndarray  # i32[N] index into tasks
    trial: np.ndarray  # i32[N] trial number within its task
    omega: np.ndarray  # f32[N]
    max_steps: int  # the longest horizon of the batch's tasks (static: the scan length)
    instructions: tuple[str, ...] = ()  # each task's instruction as given to the policy
    # each task's own bucket when `scene` is a union of several (`pack_buckets`); () = `scene`'s
    own_keys: tuple[sc_compile.BucketKey, ...] = ()

    def tokens_for(self, config) -> np.ndarray:
        """i32[num_tasks, config.max_tokens]: the instructions as a model of `config` reads them."""
        if self.tokens.shape[1] == config.max_tokens and config.vocab_size == VOCAB_SIZE:
            return self.tokens
        if len(self.instructions) != len(self.tasks):
            raise ValueError("this TrialBatch has no instructions to tokenize at another length")
        return tokenize_batch(self.instructions, config.vocab_size, config.max_tokens)

    @property
    def horizons(self) -> np.ndarray:
        """i32[num_tasks] each task's own horizon (traced; <= max_steps)."""
        return np.asarray([t.max_steps for t in self.tasks], np.int32)


def group_by_bucket(tasks: Sequence[TaskSpec]) -> list[tuple[sc_compile.BucketKey, list[TaskSpec]]]:
    """Tasks grouped by merged topology bucket (same fixtures -> one bucket)."""
    keys = [sc_compile.bucket_key(t) for t in tasks]
    merged = sc_compile.merge_keys(keys)
    out = []
    for mk in merged:
        out.append((mk, [t for t, k in zip(tasks, keys, strict=True) if k.fixtures == mk.fixtures]))
    return out


PACK_BELOW = 512  # trials: units this small run at a GPU's launch latency (benchmarks/README.md)


def pack_buckets(
    groups: Sequence[tuple[sc_compile.BucketKey, list[TaskSpec]]],
    is_small: Callable[[Sequence[TaskSpec]], bool],
) -> list[tuple[sc_compile.BucketKey, list[TaskSpec], list[sc_compile.BucketKey]]]:
    """(bucket, tasks, each task's own bucket): the small buckets packed first-fit, in order,
    into unions (`scenes.compile.union_key`) of buckets with the same longest horizon (the
    union's scan length: a shorter bucket would pay for the longer), while the union holds
    every task's objects, fixtures and regions in NUM_TOKENS observation tokens and MAX_REGIONS
    regions, and until it is no longer small. A union runs
    its tasks' trials from the same initial states and observations as their own buckets (one
    program instead of several; physics equal up to floating point: the union has more bodies)."""
    out: list[tuple] = []
    packs: list[int] = []  # indices into `out` of the unions still small enough to grow
    for key, sub in groups:
        owns = [key] * len(sub)
        if not is_small(sub):
            out.append((key, list(sub), owns))
            continue
        for i in packs:
            pkey, psub, powns = out[i]
            cand = sc_compile.union_key([*dict.fromkeys(powns), key])
            if (
                is_small(psub)
                and _horizon(psub) == _horizon(sub)
                and _holds(cand, psub + list(sub), powns + owns)
            ):
                out[i] = (cand, psub + list(sub), powns + owns)
                break
        else:
            packs.append(len(out))
            out.append((key, list(sub), owns))
    return out


def _horizon(tasks) -> int:
    return max(t.max_steps for t in tasks)


def _holds(key: sc_compile.BucketKey, tasks, owns) -> bool:
    if sc_compile.num_tokens(key) > sc_compile.NUM_TOKENS:
        return False
    scene = sc_compile.build_scene(key)
    try:
        for t, o in zip(tasks, owns, strict=True):
            sc_compile.task_params(scene, t, t.index, own=o)
    except sc_compile.SceneError:  # e.g. more than MAX_REGIONS regions
        return False
    return True


def trial_rng(seed, task_index, trial):
    """The rng of one trial: a function of (seed, task index, trial number) only (each may be
    traced; a uint32 seed gives the key of the same Python int)."""
    base = jax.random.PRNGKey(seed)
    return jax.random.fold_in(jax.random.fold_in(base, task_index), trial)


def make_trials(
    tasks: Sequence[TaskSpec],
    trials: int,
    omegas: Sequence[float],
    instruction_override: Callable[[TaskSpec], str] | None = None,
    pack_below: int = 0,
) -> list[TrialBatch]:
    """One TrialBatch per topology bucket: every task x trial x omega, omega fastest.

    Tasks of a bucket with different horizons share the batch (one compile): the scan runs the
    longest horizon and each trial stops counting at its own (`TrialBatch.horizons`). With
    `pack_below`, buckets of fewer trials than that are packed into unions (`pack_buckets`):
    fewer, larger programs, the same initial states and observations.
    """
    groups = [(k, sub, [k] * len(sub)) for k, sub in group_by_bucket(tasks)]
    if pack_below:
        groups = pack_buckets(
            [g[:2] for g in groups], lambda sub: len(sub) * trials * len(omegas) < pack_below
        )
    batches = []
    for key, sub, owns in groups:
        scene = sc_compile.build_scene(key)
        params = sc_compile.stack_params(
            [
                sc_compile.task_params(scene, t, t.index, own=o)
                for t, o in zip(sub, owns, strict=True)
            ]
        )
        text = [instruction_override(t) if instruction_override else t.instruction for t in sub]
        nt, no = len(sub), len(omegas)
        batches.append(
            TrialBatch(
                scene=scene,
                tasks=tuple(sub),
                params=params,
                tokens=tokenize_batch(text),
                instructions=tuple(text),
                task_index=np.repeat(np.arange(nt, dtype=np.int32), trials * no),
                trial=np.tile(np.repeat(np.arange(trials, dtype=np.int32), no), nt),
                omega=np.tile(np.asarray(omegas, np.float32), nt * trials),
                max_steps=max(t.max_steps for t in sub),
                own_keys=tuple(owns) if any(o != key for o in owns) else (),
            )
        )
    return batches


def trials_sharding(num_devices: int | None = None) -> NamedSharding:
    """Shards the leading (trial) axis over the visible devices (every process's, when several
    processes run; then `num_devices` must leave it at all of them)."""
    num = num_devices or jax.device_count()
    if jax.process_count() > 1 and num != jax.device_count():
        raise ValueError(
            f"num_devices={num_devices} with {jax.process_count()} processes: a multi-process "
            f"run shards over all {jax.device_count()} devices"
        )
    devices = np.array(jax.devices()[:num])
    return NamedSharding(Mesh(devices, ("trials",)), PartitionSpec("trials"))


def check_seed(seed) -> int:
    """`seed` as an int, or a ValueError: base seeds are uint32 (the rng key of a larger or
    negative Python int would need 64-bit integers)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise ValueError(f"base seed must be an integer in [0, 2**32), got {seed!r}")
    return int(seed)


class Evaluator:
    """Compiled evaluation of one TrialBatch's bucket with a guided policy (or the expert)."""

    def __init__(
        self,
        batch: TrialBatch,
        rollout_cfg: RolloutConfig,
        guided_apply=None,
        seed: int = 0,
        expert_row: int | None = None,
        num_devices: int | None = None,
        tokens: np.ndarray | None = None,
        impl: str = "jax",
        chunk_size: int | None = None,
        early_exit: bool = False,
    ):
        """`impl` picks the physics (`Env`'s). MuJoCo Warp ("warp") sizes its contact pool for
        the trials of one call, so it needs `chunk_size` (every chunk then runs at that size) and
        runs on one device (the first, unless `num_devices` asks for more: an error).

        `early_exit` (policy rollouts): a chunk's loop stops once every trial in it is done or
        past its own horizon (`rollout.make_rollout`'s `axis_name`); the metrics are the same,
        `run_chunk(..., with_steps=True)` says how many control steps ran. Off: every chunk
        simulates all `wait_steps + max_steps` (what the fixed-length benchmarks time)."""
        self.batch = batch
        self.seed = check_seed(seed)  # the default of `run_chunk`'s traced `seed`
        if impl == "warp" and num_devices is None:
            num_devices = 1
        self.sharding = trials_sharding(num_devices)
        self.num_devices = self.sharding.mesh.devices.size
        self.warp_worlds = 0
        if impl == "warp":
            if self.num_devices != 1:
                raise ValueError(
                    f"impl='warp' runs on one device, not {self.num_devices}: leave num_devices "
                    "out (or 1), or use impl='jax' to shard trials over devices"
                )
            if chunk_size is None or chunk_size < 1:
                raise ValueError(
                    "impl='warp' sizes its contact pool for one chunk of trials: pass chunk_size"
                )
            self.warp_worlds = self.padded_size(chunk_size)
        env = Env(batch.scene, impl=impl, warp_worlds=self.warp_worlds)
        self.impl = env.impl
        params_all = batch.params
        # the instructions at the policy's token length (`TrialBatch.tokens_for`)
        tokens_all = jnp.asarray(batch.tokens if tokens is None else tokens)
        global_index = jnp.asarray(np.array([t.index for t in batch.tasks], np.int32))
        horizons = jnp.asarray(batch.horizons)
        if expert_row is None:
            axis = TRIALS_AXIS if early_exit else None
            rollout = make_rollout(env, guided_apply, rollout_cfg, axis_name=axis)

            def one(policy_params, seed, ti, trial, omega):
                task = jax.tree.map(lambda x: x[ti], params_all)
                rng = trial_rng(seed, global_index[ti], trial)
                return rollout(policy_params, task, tokens_all[ti], rng, omega, horizons[ti])
        else:
            rollout = make_expert_rollout(env, rollout_cfg, expert_row)

            total = rollout_cfg.wait_steps + rollout_cfg.max_steps

            def one(policy_params, seed, ti, trial, omega):
                task = jax.tree.map(lambda x: x[ti], params_all)
                rng = trial_rng(seed, global_index[ti], trial)
                return rollout(task, rng, horizons[ti]), jnp.int32(total)

        # the base seed is an input like the trials and omega: one program serves every seed
        self._fn = jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0, 0), axis_name=TRIALS_AXIS))
        self._replicated = NamedSharding(self.sharding.mesh, PartitionSpec())
        self._compiled: dict[int, object] = {}

    def padded_size(self, chunk_size: int) -> int:
        """The compiled batch size of a chunk: chunk_size rounded up to the device count."""
        return -(-chunk_size // self.num_devices) * self.num_devices

    def _size(self, chunk_size: int) -> int:
        size = self.padded_size(chunk_size)
        if self.warp_worlds and size != self.warp_worlds:
            raise ValueError(
                f"this Evaluator's Warp physics was sized for chunks of {self.warp_worlds} trials, "
                f"not {size}: make one Evaluator per chunk size (chunk_size={size})"
            )
        return size

    def compile(self, policy_params, chunk_size: int) -> float:
        """Compiles the chunk program ahead of time (thread-safe: a sweep compiles its programs
        in parallel threads); returns the seconds it took."""
        t0 = time.time()
        size = self._size(chunk_size)
        specs = [
            jax.ShapeDtypeStruct((size,), dt, sharding=self.sharding)
            for dt in (jnp.int32, jnp.int32, jnp.float32)
        ]
        seed = jax.ShapeDtypeStruct((), jnp.uint32, sharding=self._replicated)
        self._compiled[size] = self._fn.lower(policy_params, seed, *specs).compile()
        return time.time() - t0

    def is_compiled(self, chunk_size: int) -> bool:
        """Whether ``compile`` has built the program for chunks of `chunk_size`."""
        return self._size(chunk_size) in self._compiled

    def run_chunk(
        self,
        policy_params,
        sel: np.ndarray,
        chunk_size: int,
        omega=None,
        with_steps: bool = False,
        seed: int | None = None,
    ):
        """Metrics (host numpy) of trials `sel` (indices into the batch), padded to chunk_size;
        with `with_steps`, (metrics, control steps the chunk's loop simulated).

        `omega` (f32[len(batch)]) replaces the batch's guidance scales and `seed` the base seed
        (default: the constructor's): traced inputs, so any values reuse the compiled program.
        """
        b = self.batch
        n = len(sel)
        size = self._size(chunk_size)
        if n > size:
            raise ValueError(f"{n} trials do not fit a chunk of {size}")
        pad = np.concatenate([sel, np.full(size - n, sel[-1])])
        om = b.omega if omega is None else np.asarray(omega, np.float32)
        if om.shape != b.omega.shape:
            raise ValueError(
                f"omega has shape {om.shape}; expected {b.omega.shape} (one per trial)"
            )
        args = [
            distributed.to_global(np.asarray(x[pad], dt), self.sharding)
            for x, dt in ((b.task_index, np.int32), (b.trial, np.int32), (om, np.float32))
        ]
        s = self.seed if seed is None else check_seed(seed)
        base = distributed.to_global(np.asarray(s, np.uint32), self._replicated)
        with warp_backend.gc_paused(self.impl):  # Warp's callbacks run until to_host returns
            out, steps = distributed.to_host(
                self._compiled.get(size, self._fn)(policy_params, base, *args)
            )
        metrics = jax.tree.map(lambda x: x[:n], out)
        return (metrics, int(steps[0])) if with_steps else metrics


def chunks(num_trials: int, chunk_size: int) -> Iterator[np.ndarray]:
    for start in range(0, num_trials, chunk_size):
        yield np.arange(start, min(start + chunk_size, num_trials))


def records(batch: TrialBatch, sel: np.ndarray, metrics, extra: dict) -> list[dict]:
    """Compact per-trial records (DESIGN.md's trial record) of one chunk."""
    names = _target_names(batch)
    # a union's touch targets by their index in the task's own bucket, as if it ran there
    own_names = (
        [
            sc_compile.target_names(sc_compile.build_scene(own), t)
            for t, own in zip(batch.tasks, batch.own_keys, strict=True)
        ]
        if batch.own_keys
        else []
    )
    out = []
    for j, i in enumerate(sel):
        ti = int(batch.task_index[i])
        t = batch.tasks[ti]
        ft = int(metrics.first_touched[j])
        name = names[ti][ft] if ft >= 0 else ""
        if ft >= 0 and own_names:
            ft = own_names[ti].index(name)
        gp = metrics.grasp_pos[j]
        out.append(
            {
                "suite": t.suite,
                "task": t.name,
                "task_index": int(t.index),
                "layout": t.layout,
                "scene": t.layout,
                "target_name": t.faithful_targets[0] if t.faithful_targets else "",
                "instruction": t.instruction,
                "seed": int(batch.trial[i]),
                "omega": float(batch.omega[i]),
                "first_touched": ft,
                "first_touched_name": name,
                "faithful_grounding": bool(metrics.faithful_grounding[j]),
                "biased_grounding": bool(metrics.biased_grounding[j]),
                "faithful_success": bool(metrics.faithful_success[j]),
                "biased_success": bool(metrics.biased_success[j]),
                "first_touch_step": int(metrics.first_touch_step[j]),
                "faithful_success_step": int(metrics.faithful_success_step[j]),
                "biased_success_step": int(metrics.biased_success_step[j]),
                "faithful_subgoals": int(metrics.faithful_subgoals[j]),
                "num_subgoals": len(t.faithful),
                "grasp_pos": [float(v) for v in gp],
                "invalid": bool(metrics.invalid[j]),
                **extra,
            }
        )
    return out


def _target_names(batch: TrialBatch) -> list[list[str]]:
    return [sc_compile.target_names(batch.scene, t) for t in batch.tasks]
