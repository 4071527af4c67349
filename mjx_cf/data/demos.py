"""Expert demonstrations, generated batched on device, stored as arrays with a manifest.

The data design is what produces (or removes) the vision shortcut, so every knob is a config
value (`DataConfig`):

* **pretraining corpus** — randomized layouts (`scenes.randomize`) where only the instruction says
  what to do: teaches language grounding;
* **finetuning corpus** — the LIBERO layouts with their in-domain tasks (L_in, all four LIBERO
  suites by default, like a multi-suite LIBERO finetune), many demos each; the under-observed
  counterfactual tasks (L_out) get `lout_demos` each (0 or 1); CF-OOD objects none; optionally a
  fraction of pretraining demos mixed in (`finetune_mix_pretrain`).

Corpora span several topology buckets; demos are generated per (bucket, episode length) group —
one compile each — and concatenated (observations have one shape across buckets).

Demos are the scripted expert with Gaussian action noise on the executed action (the label stays
the clean expert action, DART-style), seeded from (config seed, task, episode). Only successful
episodes are kept, from step 0 to `tail_steps` after the goal first holds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env
from mjx_cf.expert import expert as expert_lib
from mjx_cf.expert.expert import expert_action
from mjx_cf.policies.tokenizer import tokenize_batch
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes.layouts import Layout
from mjx_cf.scenes.randomize import RandomConfig, random_task
from mjx_cf.scenes.registry import IN_DOMAIN_SUITES, TaskSpec, get_suite


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Knobs of the demonstration corpora (the knobs that make the shortcut)."""

    layout_suites: tuple[str, ...] = IN_DOMAIN_SUITES  # in-domain suites: the finetuning scenes
    cf_suites: tuple[str, ...] = (
        "libero_cf_spatial",
        "libero_cf_object",
        "libero_cf_long",
    )  # L_out
    # randomized pretraining layouts reuse these layouts' fixtures, pretrain_tasks split over them
    pretrain_layouts: tuple[str, ...] = (
        "libero_spatial/0",
        "libero_object/0",
        "libero_goal/0",
        "libero_10/0",
    )
    pretrain_tasks: int = 256  # randomized layouts (in all)
    pretrain_demos_per_task: int = 2
    lin_demos: int = 50  # demos per in-domain task (LIBERO has 50)
    lout_demos: int = 0  # demos per counterfactual task (0 or 1 in the paper's real-world setup)
    finetune_mix_pretrain: float = 0.0  # fraction of pretraining samples mixed into finetuning
    # expert episodes are cut here: the noiseless expert needs 29-86 steps on LIBERO-Goal (77 for
    # "open the top drawer and put the bowl inside", 77-86 for "push the plate to the front of the
    # stove"; docs/results/expert_steps_cpu_2026-12-20), and noisy episodes that run past the cut
    # are dropped (the cpu_all presets' 70 kept 3-4 of 10 for those two tasks)
    episode_steps: int = 110
    long_episode_steps: int = 240  # ... and here for long-horizon tasks (LIBERO-10: 61-155 steps)
    tail_steps: int = 4
    action_noise: float = 0.1  # std of the noise added to the executed translation action
    horizon: int = 8  # action-chunk length of the labels
    batch: int = 256  # trials per device call
    seed: int = 0
    randomize: RandomConfig = RandomConfig()


def pretrain_bucket(base: sc_compile.BucketKey) -> sc_compile.BucketKey:
    """The base bucket with extra solid slots for varied pretraining scenes (<= 10 tokens)."""
    slots = dict(base.slots)
    free = sc_compile.NUM_TOKENS - len(base.fixtures) - sum(slots.values())
    slots["solid"] = slots.get("solid", 0) + max(free, 0)
    return sc_compile.BucketKey(base.fixtures, tuple(sorted(slots.items())))


@dataclasses.dataclass(frozen=True)
class Group:
    """Tasks of one corpus that share a bucket and an episode length (one compile)."""

    key: sc_compile.BucketKey
    tasks: tuple[TaskSpec, ...]
    layouts: tuple[Layout | None, ...]
    demos: tuple[int, ...]
    steps: int


def episode_steps(cfg: DataConfig, task: TaskSpec) -> int:
    """Expert episode length of a task: short for single-goal tasks, long for LIBERO-10's."""
    return cfg.long_episode_steps if task.max_steps > 300 else cfg.episode_steps


@dataclasses.dataclass(frozen=True)
class Takeover:
    """A trained policy drives each episode's first `k` control steps, `k ~ U[lo, hi]` drawn per
    episode; then the expert takes over from wherever the policy left the scene (recovery demos,
    DAgger-style: the expert is a pure function of the state, so it can start anywhere).

    Only the expert's part of an episode is recorded, and only when the expert then completes the
    task after step `k` (an episode the policy finished itself teaches nothing new).

    Fields:
      graphdef, params: the policy (`policies.checkpoint.load_policy`); `model.apply_chunk`.
      tokens: i32[num_tasks, L] each task's instruction as the policy reads it
        (`tokenize_batch(texts, config.vocab_size, config.max_tokens)`).
      lo, hi: takeover step range (inclusive), 0 <= lo <= hi < episode steps.
      replan: actions of each chunk the policy executes before it is queried again.
    """

    graphdef: object
    params: object
    tokens: np.ndarray
    lo: int
    hi: int
    replan: int = 4


def _noisy_expert(env: Env, s, key, noise: float):
    """(clean label, executed action) of the expert at state `s`: DART noise on the translation."""
    clean = expert_action(env, s, 0)
    eps = noise * jax.random.normal(key, (7,))
    eps = eps.at[3:].set(0.0)  # translation only: the gripper command stays clean
    return clean, jnp.clip(clean + eps, -1.0, 1.0)


def episode_outcome(success: bool, success_step: int, start: int) -> str:
    """What becomes of an episode whose recorded part starts at control step `start` (0 for a
    demo; the takeover step for a recovery episode): "kept" when the goal first holds at or after
    it, "policy_done" when it held before it (the policy finished the task itself: nothing to
    recover from), "failed" when it never held."""
    if not success:
        return "failed"
    return "policy_done" if success_step < start else "kept"


def _rollout_fn(env: Env, steps: int, noise: float, takeover: Takeover | None = None):
    if takeover is None:

        def rollout(task, rng):
            k_reset, k_noise = jax.random.split(rng)
            state = env.reset(task, k_reset)

            def body(s, key):
                obs = env.observe(s)
                clean, executed = _noisy_expert(env, s, key, noise)
                return env.step(s, executed), (obs, clean, s.done)

            final, (obs, act, done_before) = jax.lax.scan(
                body, state, jax.random.split(k_noise, steps)
            )
            return final.metrics, obs, act, done_before

        return jax.jit(jax.vmap(rollout))

    from mjx_cf.policies import model as model_lib

    to = takeover
    if not 0 <= to.lo <= to.hi < steps:
        raise ValueError(
            f"takeover steps [{to.lo}, {to.hi}] must lie in [0, {steps - 1}] (episode of {steps} "
            "steps); lower the takeover range or raise the episode length"
        )

    def policy_chunk(params, s, tokens, key):
        obs = jax.tree.map(lambda x: x[None], env.observe(s))
        return model_lib.apply_chunk(to.graphdef, params, obs, tokens[None], key)[0]

    def rollout_taken(params, lo, hi, task, rng, tokens):
        k_reset, k_noise = jax.random.split(rng)
        k_switch, k_policy = jax.random.split(jax.random.fold_in(rng, 1))
        k = jax.random.randint(k_switch, (), lo, hi + 1)
        state = env.reset(task, k_reset)
        shape = jax.eval_shape(policy_chunk, params, state, tokens, k_policy).shape

        def body(carry, x):
            s, chunk = carry
            t, key = x
            # the predicate depends on the step (and the unbatched range) alone: under vmap one fused
            # policy call per query
            ask = (t % to.replan == 0) & (t <= hi)
            chunk = jax.lax.cond(
                ask,
                lambda: policy_chunk(params, s, tokens, jax.random.fold_in(k_policy, t)),
                lambda: chunk,
            )
            obs = env.observe(s)
            clean, executed = _noisy_expert(env, s, key, noise)
            a = jnp.where(t < k, chunk[t % to.replan], executed)
            return (env.step(s, a), chunk), (obs, clean, s.done)

        xs = (jnp.arange(steps), jax.random.split(k_noise, steps))
        (final, _), (obs, act, done_before) = jax.lax.scan(
            body, (state, jnp.zeros(shape, jnp.float32)), xs
        )
        return final.metrics, obs, act, done_before, k

    # the policy's weights and the takeover range are traced arguments (a new range or checkpoint
    # does not recompile); task, rng and tokens are per episode
    return jax.jit(jax.vmap(rollout_taken, in_axes=(None, None, None, 0, 0, 0)))


def generate(
    scene: sc_compile.Scene,
    tasks: Sequence[TaskSpec],
    demos_per_task: Sequence[int],
    cfg: DataConfig,
    layouts: Sequence[Layout | None] | None = None,
    stream: int = 0,
    progress=None,
    steps: int | None = None,
    takeover: Takeover | None = None,
) -> dict[str, np.ndarray]:
    """Runs the expert batched on one bucket and returns training arrays (successful episodes).

    Args:
      scene: compiled bucket all tasks fit.
      tasks: the tasks; `layouts[i]` overrides the registry layout (random tasks).
      demos_per_task: episodes to run per task.
      cfg: data config (noise, steps, horizon, batch, seed).
      stream: distinguishes corpora so their seeds never coincide.
      progress: optional callable(done, total).
      steps: episode length (default `cfg.episode_steps`).
      takeover: a policy that drives each episode's first steps (`Takeover`: recovery demos from
        the states the policy reaches; only the expert's part is recorded).

    Returns:
      dict of arrays in the `policies.dataset` format plus per-task counts: `kept_per_task`
      (episodes kept) and `policy_done_per_task` (takeover episodes the policy itself finished
      before the expert took over: dropped, they show the expert nothing to recover from).
    """
    layouts = layouts or [None] * len(tasks)
    params = [
        sc_compile.task_params(scene, t, i, lay)
        for i, (t, lay) in enumerate(zip(tasks, layouts, strict=True))
    ]
    stacked = sc_compile.stack_params(params)
    tokens = tokenize_batch([t.instruction for t in tasks])
    env = Env(scene)
    steps = steps or cfg.episode_steps
    fn = _rollout_fn(env, steps, cfg.action_noise, takeover)
    if takeover is not None and len(takeover.tokens) != len(tasks):
        raise ValueError(
            f"the takeover policy's tokens cover {len(takeover.tokens)} tasks, not {len(tasks)}"
        )
    task_idx = np.concatenate([np.full(n, i, np.int32) for i, n in enumerate(demos_per_task)])
    episode = np.concatenate([np.arange(n, dtype=np.int32) for n in demos_per_task])
    base = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), stream)
    out = {
        k: []
        for k in (
            "proprio",
            "objects",
            "object_mask",
            "tokens",
            "actions",
            "action_mask",
            "episode",
            "task_id",
        )
    }
    kept = np.zeros(len(tasks), np.int64)
    policy_done = np.zeros(len(tasks), np.int64)  # takeover: the policy finished before handover
    total = len(task_idx)
    ep_counter = 0
    for start in range(0, total, cfg.batch):
        sel = np.arange(start, min(start + cfg.batch, total))
        pad = cfg.batch - len(sel)
        sel_p = np.concatenate([sel, np.full(pad, sel[-1])])
        ti = task_idx[sel_p]
        rngs = jax.vmap(lambda t, e: jax.random.fold_in(jax.random.fold_in(base, t), e))(
            jnp.asarray(ti), jnp.asarray(episode[sel_p])
        )
        idx = jnp.asarray(ti)
        batch_task = jax.tree.map(lambda x, idx=idx: x[idx], stacked)
        if takeover is None:
            metrics, obs, act, done_before = jax.device_get(fn(batch_task, rngs))
            start_step = np.zeros(len(sel_p), np.int64)
        else:
            pol_tokens = jnp.asarray(takeover.tokens)[idx]
            metrics, obs, act, done_before, start_step = jax.device_get(
                fn(takeover.params, takeover.lo, takeover.hi, batch_task, rngs, pol_tokens)
            )
        for j in range(len(sel)):
            k0 = int(start_step[j])
            outcome = episode_outcome(
                bool(metrics.faithful_success[j]), int(metrics.faithful_success_step[j]), k0
            )
            policy_done[ti[j]] += outcome == "policy_done"
            if outcome != "kept":
                continue
            t_end = min(int(metrics.faithful_success_step[j]) + cfg.tail_steps, steps)
            a = act[j, :t_end]
            H = cfg.horizon
            idx_h = np.arange(k0, t_end)[:, None] + np.arange(H)[None, :]
            amask = idx_h < t_end
            chunks = a[np.minimum(idx_h, t_end - 1)]
            n = t_end - k0
            out["proprio"].append(obs["proprio"][j, k0:t_end])
            out["objects"].append(obs["objects"][j, k0:t_end])
            out["object_mask"].append(obs["object_mask"][j, k0:t_end])
            out["tokens"].append(np.repeat(tokens[ti[j]][None], n, axis=0))
            out["actions"].append(chunks.astype(np.float32))
            out["action_mask"].append(amask)
            out["episode"].append(np.full(n, ep_counter, np.int32))
            out["task_id"].append(np.full(n, ti[j], np.int32))
            kept[ti[j]] += 1
            ep_counter += 1
        if progress is not None:
            progress(min(start + cfg.batch, total), total)
    arrays = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in out.items()}
    arrays["kept_per_task"] = kept
    arrays["policy_done_per_task"] = policy_done
    return arrays


def _groups(tasks, layouts, demos, cfg: DataConfig, keys=None) -> list[Group]:
    """Splits tasks into (merged bucket, episode length) groups, keeping their order within."""
    keys = keys or [sc_compile.bucket_key(t) for t in tasks]
    out = []
    for mk in sc_compile.merge_keys(keys):
        idx = [i for i, k in enumerate(keys) if k.fixtures == mk.fixtures]
        for steps in sorted({episode_steps(cfg, tasks[i]) for i in idx}):
            sub = [i for i in idx if episode_steps(cfg, tasks[i]) == steps]
            out.append(
                Group(
                    mk,
                    tuple(tasks[i] for i in sub),
                    tuple(layouts[i] for i in sub),
                    tuple(demos[i] for i in sub),
                    steps,
                )
            )
    return out


def corpus_tasks(cfg: DataConfig, which: str) -> list[Group]:
    """The groups (bucket, tasks, layouts, demos per task, steps) of the 'pretrain' or 'finetune' corpus."""
    if which == "pretrain":
        rng = np.random.default_rng(cfg.seed)
        groups = []
        n_lay = len(cfg.pretrain_layouts)
        if n_lay == 0:
            raise ValueError(
                "pretrain_layouts is empty; name at least one layout, e.g. libero_spatial/0"
            )
        index = 0
        for li, lay in enumerate(cfg.pretrain_layouts):
            base = [t for s in IN_DOMAIN_SUITES for t in get_suite(s) if t.layout == lay]
            if not base:
                raise ValueError(
                    f"pretrain layout {lay!r} has no in-domain task; use e.g. libero_spatial/0"
                )
            key = pretrain_bucket(sc_compile.bucket_key(base[0]))
            n = cfg.pretrain_tasks // n_lay + (li < cfg.pretrain_tasks % n_lay)
            pairs = [
                random_task(key, rng, index + i, cfg.randomize, base_layout=lay) for i in range(n)
            ]
            index += n
            if pairs:
                groups.append(
                    Group(
                        key,
                        tuple(p[0] for p in pairs),
                        tuple(p[1] for p in pairs),
                        (cfg.pretrain_demos_per_task,) * n,
                        cfg.episode_steps,
                    )
                )
        return groups
    if which == "finetune":
        lin = [t for s in cfg.layout_suites for t in get_suite(s)]
        cf = [t for s in cfg.cf_suites for t in get_suite(s)] if cfg.lout_demos > 0 else []
        tasks = lin + cf
        demos = [cfg.lin_demos] * len(lin) + [cfg.lout_demos] * len(cf)
        return _groups(tasks, [None] * len(tasks), demos, cfg)
    raise ValueError(f"unknown corpus {which!r}; use 'pretrain' or 'finetune'")


def apply_overrides(cfg: DataConfig, overrides: Sequence[str]) -> DataConfig:
    """Dotted ``key=value`` overrides (e.g. ``lin_demos=10``, ``randomize.include_ood=false``)."""
    from mjx_cf.policies.config import apply_overrides as _apply

    return _apply(cfg, list(overrides))


def _group_tag(g: Group, cfg: DataConfig, stream: int) -> str:
    """A content hash of what a group's demos depend on (names the group's cache file).

    That is the group itself (bucket, tasks, layouts, demos per task, episode length), the corpus
    stream, the expert-episode settings and the expert's revision; not the other knobs, so
    changing e.g. `lin_demos` regenerates only the finetuning groups and keeps the pretraining ones.
    """
    episode = (cfg.seed, cfg.action_noise, cfg.tail_steps, cfg.horizon, cfg.batch)
    episode += (expert_lib.REVISION,)
    text = repr((g.key, g.tasks, g.layouts, g.demos, g.steps, stream, episode))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def corpus_tag(cfg: DataConfig, which: str) -> str:
    """A content hash of a corpus: its groups' tags (and the pretraining mix of a finetune corpus).

    Two configs with the same tag build the same dataset, whatever their other knobs.
    """
    parts = [_group_tag(g, cfg, 0 if which == "pretrain" else 1) for g in corpus_tasks(cfg, which)]
    if which == "finetune" and cfg.finetune_mix_pretrain > 0:
        parts += [cfg.finetune_mix_pretrain, corpus_tag(cfg, "pretrain")]
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def starved_tasks(
    group: Group, kept: np.ndarray, cfg: DataConfig, policy_done: np.ndarray | None = None
) -> list[str]:
    """Warnings for the group's tasks of >= 4 demos whose expert succeeded in < half of them
    within the episode length (their demos are dropped: the policy sees that task rarely).

    With `policy_done` (recovery demos: episodes the policy finished before the expert took over,
    dropped as nothing to recover from), those are left out of the count and named apart."""
    done = np.zeros(len(group.tasks), np.int64) if policy_done is None else policy_done
    knob = (
        "data.long_episode_steps" if group.steps == cfg.long_episode_steps else "data.episode_steps"
    )
    default_noise = DataConfig.__dataclass_fields__["action_noise"].default
    if cfg.action_noise > default_noise:  # the noisier expert fails more often, whatever the length
        knob += f" or lower data.action_noise (now {cfg.action_noise:g}, default {default_noise:g})"
    return [
        f"  ! {t.suite} {t.instruction!r}: {int(k)}/{n - int(p)} expert episodes succeeded within "
        f"{group.steps} steps (the rest are dropped"
        + (f"; {int(p)} more the policy finished before the expert took over" if p else "")
        + f"); raise {knob} to keep more"
        for t, n, k, p in zip(group.tasks, group.demos, kept, done, strict=True)
        if n - p >= 4 and 2 * k < n - p
    ]


def _generate_groups(
    groups: Sequence[Group],
    cfg: DataConfig,
    stream: int,
    verbose: bool,
    cache_dir=None,
    log=None,
    takeover_of=None,
    takeover_tag: str = "",
):
    """Expert demos of every group, concatenated (episode and task ids made global).

    With `cache_dir`, each group's arrays are saved there when done (atomically) and reused by a
    later call with the same config, so a killed run loses at most the group in flight.
    `takeover_of(group) -> Takeover` makes them recovery demos (one device call per group of at
    most `cfg.batch` episodes, not padded to it), cached only with a `takeover_tag` naming the
    policy's weights and the takeover range (the group's tag does not).
    """
    from tqdm.auto import tqdm

    bar = tqdm(
        total=int(sum(sum(g.demos) for g in groups)), desc="demos", unit="ep", disable=not verbose
    )
    parts, tasks, kept = [], [], []
    done = 0
    if takeover_of is not None and not takeover_tag:
        cache_dir = None  # the group's tag alone would reuse another policy's recovery demos
    for g in groups:

        def progress(d, _total, done=done):
            bar.n = done + d
            bar.refresh()

        tag = _group_tag(g, cfg, stream)
        if takeover_tag:
            tag = hashlib.sha256(f"{tag}:{takeover_tag}".encode()).hexdigest()[:16]
        cached = Path(cache_dir) / f"group_{tag}.npz" if cache_dir else None
        t0 = time.time()
        hit = cached is not None and cached.exists()
        if hit:
            with np.load(cached) as f:
                arr = {k: f[k] for k in f.files}
        else:
            arr = generate(
                sc_compile.build_scene(g.key),
                g.tasks,
                g.demos,
                cfg
                if takeover_of is None
                else dataclasses.replace(cfg, batch=min(cfg.batch, sum(g.demos))),
                g.layouts,
                stream=stream,
                progress=progress,
                steps=g.steps,
                takeover=None if takeover_of is None else takeover_of(g),
            )
            if cached is not None:
                cached.parent.mkdir(parents=True, exist_ok=True)
                tmp = cached.with_suffix(".tmp.npz")
                np.savez_compressed(tmp, **arr)
                os.replace(tmp, cached)
        done += sum(g.demos)
        k = arr.pop("kept_per_task")
        policy_done = arr.pop("policy_done_per_task", None)  # absent from older cached groups
        kept.append(k)
        if log is not None:
            log(
                f"  {g.key.name} ({len(g.tasks)} tasks, {g.steps} steps): {int(k.sum())}/{sum(g.demos)} "
                f"episodes kept{' (cached)' if cached is not None and hit else ''}, {time.time() - t0:.0f} s"
            )
            if takeover_of is not None and policy_done is not None and policy_done.any():
                log(
                    f"    {int(policy_done.sum())} more the policy finished before the expert took "
                    "over (dropped: nothing to recover from)"
                )
            for line in starved_tasks(g, k, cfg, policy_done if takeover_of is not None else None):
                log(line)
        parts.append(arr)
        tasks.extend(g.tasks)
    bar.close()
    return (
        _concat(parts, [len(g.tasks) for g in groups]),
        tasks,
        np.concatenate(kept) if kept else np.zeros(0, np.int64),
    )


def cache_group(cfg: DataConfig, which: str, k: int, cache_dir, log=None) -> None:
    """Generates group `k` of a corpus into `cache_dir` (what parallel workers run)."""
    groups = corpus_tasks(cfg, which)
    if not 0 <= k < len(groups):
        raise ValueError(f"the {which} corpus has {len(groups)} groups; got group {k}")
    _generate_groups([groups[k]], cfg, 0 if which == "pretrain" else 1, False, cache_dir, log)


def _concat(
    parts: Sequence[dict[str, np.ndarray]], num_tasks: Sequence[int]
) -> dict[str, np.ndarray]:
    """Concatenates datasets (part i covers num_tasks[i] tasks), offsetting `episode` and `task_id`
    so they stay unique and index the concatenated task list."""
    out: dict[str, list[np.ndarray]] = {}
    ep_off = task_off = 0
    for p, nt in zip(parts, num_tasks, strict=True):
        if len(p.get("episode", ())) > 0:
            for k, v in p.items():
                v = v + ep_off if k == "episode" else v + task_off if k == "task_id" else v
                out.setdefault(k, []).append(v)
            ep_off += int(p["episode"].max()) + 1
        task_off += nt
    return {k: np.concatenate(v) for k, v in out.items()}


def build_corpus(
    cfg: DataConfig,
    which: str,
    out,
    overwrite: bool = False,
    verbose: bool = False,
    cache_dir=None,
    log=None,
):
    """Generates the 'pretrain' or 'finetune' corpus and saves it as a dataset directory.

    `cache_dir` keeps each (bucket, episode length) group's demos as it finishes, so a rerun after
    a kill resumes from the finished groups.

    Returns:
      (path, summary dict) — the summary is also stored in the manifest's `data_config`.
    """
    groups = corpus_tasks(cfg, which)
    arrays, tasks, kept = _generate_groups(
        groups, cfg, 0 if which == "pretrain" else 1, verbose, cache_dir, log
    )
    if which == "finetune" and cfg.finetune_mix_pretrain > 0:
        pre, pre_tasks, _ = _generate_groups(
            corpus_tasks(cfg, "pretrain"), cfg, 0, verbose, cache_dir, log
        )
        n_fine = len(arrays.get("episode", ()))
        take = int(
            round(cfg.finetune_mix_pretrain / max(1e-9, 1 - cfg.finetune_mix_pretrain) * n_fine)
        )
        n_pre = len(pre.get("episode", ()))
        sel = np.sort(
            np.random.default_rng(cfg.seed).choice(n_pre, size=min(take, n_pre), replace=False)
        )
        arrays = _concat(
            [arrays, {k: v[sel] for k, v in pre.items()}], [len(tasks), len(pre_tasks)]
        )
        tasks = list(tasks) + [dataclasses.replace(t, suite="pretrain_mix") for t in pre_tasks]
        kept = np.concatenate([kept, np.zeros(len(pre_tasks), np.int64)])
    if not arrays:
        raise ValueError(
            f"the {which} corpus has no successful expert episode; raise episode_steps or check the "
            "expert with `python -m mjx_cf.scenes check`"
        )
    summary = {
        "corpus": which,
        "config": dataclasses.asdict(cfg),
        "buckets": sorted({g.key.name for g in groups}),
        "episodes_run": int(sum(sum(g.demos) for g in groups)),
        "episodes_kept": int(kept.sum()),
    }
    return _save(out, arrays, tasks, kept, summary, f"mjx_cf.data {which}", cfg.horizon, overwrite)


def _save(out, arrays, tasks, kept, summary: dict, created_by: str, horizon: int, overwrite: bool):
    """Writes a corpus (the summary, with samples and device added, is the manifest's data_config)."""
    from mjx_cf.policies.dataset import FORMAT_VERSION, save_dataset

    device = jax.devices()[0]
    summary = {
        **summary,
        "num_samples": int(len(arrays["episode"])),
        "device": f"{device.platform}:{device.device_kind}",
        "expert_revision": expert_lib.REVISION,
    }
    manifest = {
        "format_version": FORMAT_VERSION,
        "num_samples": int(len(arrays["episode"])),
        "horizon": horizon,
        "data_config": summary,
        "tasks": [
            {"suite": t.suite, "name": t.name, "instruction": t.instruction, "num_episodes": int(k)}
            for t, k in zip(tasks, kept, strict=True)
        ],
        "created_by": created_by,
    }
    path = save_dataset(out, arrays, manifest, overwrite=overwrite)
    return path, summary


RECOVERY_STREAM = 2  # seeds of recovery episodes: other initial states than the demos' (stream 1)


def parse_takeover(text: str) -> tuple[float, float]:
    """'LO:HI' -> (lo, hi): fractions of each episode's length, 0 <= lo <= hi < 1."""
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise ValueError(
            f"takeover {text!r} is not LO:HI; give fractions of the episode, e.g. 0.1:0.6"
        ) from None
    if not 0 <= lo <= hi < 1:
        raise ValueError(
            f"takeover {text!r}: need 0 <= LO <= HI < 1 (fractions of the episode), e.g. 0.1:0.6"
        )
    return lo, hi


def build_recovery(
    cfg: DataConfig,
    policy,
    out,
    takeover: tuple[float, float] = (0.1, 0.6),
    base=None,
    overwrite: bool = False,
    verbose: bool = False,
    log=None,
    cache_dir=None,
):
    """Recovery demos of the finetuning corpus's tasks, from the states a trained policy reaches.

    Each episode: the policy (a checkpoint, e.g. the finetuned VLA) acts for the first
    `k ~ U[lo, hi] x episode length` steps, then the expert finishes from there (`Takeover`); the
    expert's part of the episodes it completes is kept. `lin_demos` sets the episodes per task,
    seeded apart from the demos (`RECOVERY_STREAM`). With `base` (a corpus directory), the output
    is that corpus with the recovery demos appended (what one round of DAgger trains on). With
    `cache_dir`, each group's episodes are kept there as they finish (keyed on the policy's
    weights and the takeover range too), so a killed run resumes at the group it was in.

    Returns:
      (path, summary dict).
    """
    from mjx_cf.policies import checkpoint as ckpt
    from mjx_cf.policies.dataset import load_dataset

    lo, hi = takeover
    if not 0 <= lo <= hi < 1:
        raise ValueError(f"takeover {takeover}: need 0 <= lo <= hi < 1 (fractions of the episode)")
    base_ds = load_dataset(base) if base is not None else None  # a bad base fails before any work
    config, graphdef, params = ckpt.load_policy(policy)

    def takeover_of(g: Group) -> Takeover:
        texts = [t.instruction for t in g.tasks]
        tokens = tokenize_batch(texts, config.vocab_size, config.max_tokens)
        return Takeover(graphdef, params, tokens, int(lo * g.steps), int(hi * g.steps))

    groups = corpus_tasks(dataclasses.replace(cfg, lout_demos=0), "finetune")
    tag = f"{ckpt.checksum(params)}:{lo}:{hi}:{Takeover.replan}:{config}"
    arrays, tasks, kept = _generate_groups(
        groups, cfg, RECOVERY_STREAM, verbose, cache_dir, log, takeover_of, tag
    )
    if not arrays:
        raise ValueError(
            "no recovery episode succeeded; lower the takeover range (the expert gets fewer steps "
            "the later the policy hands over) or raise data.episode_steps"
        )
    summary = {
        "corpus": "recovery",
        "config": dataclasses.asdict(cfg),
        "policy": str(policy),
        "policy_checksum": ckpt.checksum(params),
        "takeover": [lo, hi],
        "buckets": sorted({g.key.name for g in groups}),
        "episodes_run": int(sum(sum(g.demos) for g in groups)),
        "episodes_kept": int(kept.sum()),
        "recovery_samples": int(len(arrays["episode"])),
    }
    if base_ds is not None:
        base_tasks = [_ManifestTask(**t) for t in base_ds.manifest["tasks"]]
        arrays = _concat([base_ds.arrays, arrays], [len(base_tasks), len(tasks)])
        tasks = base_tasks + list(tasks)
        kept = np.concatenate([[t.num_episodes for t in base_tasks], kept])
        summary["base"] = {"path": str(base), "data_config": base_ds.manifest["data_config"]}
    return _save(out, arrays, tasks, kept, summary, "mjx_cf.data recovery", cfg.horizon, overwrite)


@dataclasses.dataclass(frozen=True)
class _ManifestTask:
    """A task as a corpus manifest lists it."""

    suite: str
    name: str
    instruction: str
    num_episodes: int
