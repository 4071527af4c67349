"""Expert demonstrations, generated batched on device, stored as arrays with a manifest.

The data design is what produces (or removes) the vision shortcut, so every knob is a config
value (`DataConfig`):

* **pretraining corpus** — randomized layouts (`scenes.randomize`) where only the instruction says
  what to do: teaches language grounding;
* **finetuning corpus** — the LIBERO layouts with their in-domain tasks (L_in), many demos each;
  the under-observed counterfactual tasks (L_out) get `lout_demos` each (0 or 1); CF-OOD objects
  none; optionally a fraction of pretraining demos mixed in (`finetune_mix_pretrain`).

Demos are the scripted expert with Gaussian action noise on the executed action (the label stays
the clean expert action, DART-style), seeded from (config seed, task, episode). Only successful
episodes are kept, from step 0 to `tail_steps` after the goal first holds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env
from mjx_cf.expert.expert import expert_action
from mjx_cf.policies.tokenizer import tokenize_batch
from mjx_cf.scenes import compile as sc_compile
from mjx_cf.scenes.layouts import Layout
from mjx_cf.scenes.randomize import RandomConfig, random_task
from mjx_cf.scenes.registry import TaskSpec, get_suite


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Knobs of the demonstration corpora (the knobs that make the shortcut)."""

    layout_suite: str = "libero_spatial"  # in-domain suite whose layouts form the finetuning scenes
    cf_suite: str = "libero_cf_spatial"  # its counterfactual tasks (L_out)
    pretrain_tasks: int = 256  # randomized layouts
    pretrain_demos_per_task: int = 2
    lin_demos: int = 50  # demos per in-domain task (LIBERO has 50)
    lout_demos: int = 0  # demos per counterfactual task (0 or 1 in the paper's real-world setup)
    finetune_mix_pretrain: float = 0.0  # fraction of pretraining samples mixed into finetuning
    episode_steps: int = 90  # expert episodes are cut here (the expert needs ~25-60 steps)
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


def _rollout_fn(env: Env, steps: int, noise: float):
    def rollout(task, rng):
        k_reset, k_noise = jax.random.split(rng)
        state = env.reset(task, k_reset)

        def body(s, key):
            obs = env.observe(s)
            clean = expert_action(env, s, 0)
            eps = noise * jax.random.normal(key, (7,))
            eps = eps.at[3:].set(0.0)  # translation only: the gripper command stays clean
            s2 = env.step(s, jnp.clip(clean + eps, -1.0, 1.0))
            return s2, (obs, clean, s.done)

        final, (obs, act, done_before) = jax.lax.scan(body, state, jax.random.split(k_noise, steps))
        return final.metrics, obs, act, done_before

    return jax.jit(jax.vmap(rollout))


def generate(
    scene: sc_compile.Scene,
    tasks: Sequence[TaskSpec],
    demos_per_task: Sequence[int],
    cfg: DataConfig,
    layouts: Sequence[Layout | None] | None = None,
    stream: int = 0,
    progress=None,
) -> dict[str, np.ndarray]:
    """Runs the expert batched on one bucket and returns training arrays (successful episodes).

    Args:
      scene: compiled bucket all tasks fit.
      tasks: the tasks; `layouts[i]` overrides the registry layout (random tasks).
      demos_per_task: episodes to run per task.
      cfg: data config (noise, steps, horizon, batch, seed).
      stream: distinguishes corpora so their seeds never coincide.
      progress: optional callable(done, total).

    Returns:
      dict of arrays in the `policies.dataset` format plus `success` per episode counts.
    """
    layouts = layouts or [None] * len(tasks)
    params = [
        sc_compile.task_params(scene, t, i, lay)
        for i, (t, lay) in enumerate(zip(tasks, layouts, strict=True))
    ]
    stacked = sc_compile.stack_params(params)
    tokens = tokenize_batch([t.instruction for t in tasks])
    env = Env(scene)
    fn = _rollout_fn(env, cfg.episode_steps, cfg.action_noise)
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
        metrics, obs, act, done_before = jax.device_get(fn(batch_task, rngs))
        for j in range(len(sel)):
            if not metrics.faithful_success[j]:
                continue
            t_end = min(int(metrics.faithful_success_step[j]) + cfg.tail_steps, cfg.episode_steps)
            a = act[j, :t_end]
            H = cfg.horizon
            idx = np.arange(t_end)[:, None] + np.arange(H)[None, :]
            amask = idx < t_end
            chunks = a[np.minimum(idx, t_end - 1)]
            out["proprio"].append(obs["proprio"][j, :t_end])
            out["objects"].append(obs["objects"][j, :t_end])
            out["object_mask"].append(obs["object_mask"][j, :t_end])
            out["tokens"].append(np.repeat(tokens[ti[j]][None], t_end, axis=0))
            out["actions"].append(chunks.astype(np.float32))
            out["action_mask"].append(amask)
            out["episode"].append(np.full(t_end, ep_counter, np.int32))
            out["task_id"].append(np.full(t_end, ti[j], np.int32))
            kept[ti[j]] += 1
            ep_counter += 1
        if progress is not None:
            progress(min(start + cfg.batch, total), total)
    arrays = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in out.items()}
    arrays["kept_per_task"] = kept
    return arrays


def corpus_tasks(cfg: DataConfig, which: str):
    """(bucket key, tasks, layouts, demos per task) of the 'pretrain' or 'finetune' corpus."""
    lin = get_suite(cfg.layout_suite)
    base = sc_compile.merge_keys([sc_compile.bucket_key(t) for t in lin])
    if len(base) != 1:
        raise ValueError(
            f"{cfg.layout_suite} spans {len(base)} buckets; demos are generated per bucket"
        )
    if which == "pretrain":
        key = pretrain_bucket(base[0])
        rng = np.random.default_rng(cfg.seed)
        pairs = [random_task(key, rng, i, cfg.randomize) for i in range(cfg.pretrain_tasks)]
        return (
            key,
            [p[0] for p in pairs],
            [p[1] for p in pairs],
            [cfg.pretrain_demos_per_task] * len(pairs),
        )
    if which == "finetune":
        cf = list(get_suite(cfg.cf_suite)) if cfg.lout_demos > 0 else []
        tasks = list(lin) + cf
        keys = sc_compile.merge_keys([sc_compile.bucket_key(t) for t in tasks])
        demos = [cfg.lin_demos] * len(lin) + [cfg.lout_demos] * len(cf)
        return keys[0], tasks, [None] * len(tasks), demos
    raise ValueError(f"unknown corpus {which!r}; use 'pretrain' or 'finetune'")


def apply_overrides(cfg: DataConfig, overrides: Sequence[str]) -> DataConfig:
    """Dotted ``key=value`` overrides (e.g. ``lin_demos=10``, ``randomize.include_ood=false``)."""
    from mjx_cf.policies.config import apply_overrides as _apply

    return _apply(cfg, list(overrides))


def build_corpus(cfg: DataConfig, which: str, out, overwrite: bool = False, verbose: bool = False):
    """Generates the 'pretrain' or 'finetune' corpus and saves it as a dataset directory.

    Returns:
      (path, summary dict) — the summary is also stored in the manifest's `data_config`.
    """
    from tqdm.auto import tqdm

    from mjx_cf.policies.dataset import FORMAT_VERSION, save_dataset

    key, tasks, layouts, n_demos = corpus_tasks(cfg, which)
    scene = sc_compile.build_scene(key)
    bar = tqdm(total=int(sum(n_demos)), desc=f"{which} demos", unit="ep", disable=not verbose)

    def progress(done, total):
        bar.n = done
        bar.refresh()

    arrays = generate(scene, tasks, n_demos, cfg, layouts, stream=0 if which == "pretrain" else 1, progress=progress)
    bar.close()
    kept = arrays.pop("kept_per_task")
    if which == "finetune" and cfg.finetune_mix_pretrain > 0:
        pre_key, pre_tasks, pre_layouts, pre_n = corpus_tasks(cfg, "pretrain")
        pre = generate(sc_compile.build_scene(pre_key), pre_tasks, pre_n, cfg, pre_layouts, stream=0)
        pre.pop("kept_per_task")
        n_fine = len(arrays["episode"])
        take = int(round(cfg.finetune_mix_pretrain / max(1e-9, 1 - cfg.finetune_mix_pretrain) * n_fine))
        sel = np.random.default_rng(cfg.seed).choice(len(pre["episode"]), size=min(take, len(pre["episode"])), replace=False)
        offset = int(arrays["episode"].max()) + 1 if n_fine else 0
        for k in arrays:
            extra = pre[k][sel]
            if k == "episode":
                extra = extra + offset
            if k == "task_id":
                extra = extra + len(tasks)
            arrays[k] = np.concatenate([arrays[k], extra])
        tasks = list(tasks) + [dataclasses.replace(t, suite="pretrain_mix") for t in pre_tasks]
        kept = np.concatenate([kept, np.zeros(len(pre_tasks), np.int64)])
    device = jax.devices()[0]
    summary = {
        "corpus": which,
        "config": dataclasses.asdict(cfg),
        "bucket": key.name,
        "episodes_run": int(sum(n_demos)),
        "episodes_kept": int(kept.sum()),
        "num_samples": int(len(arrays["episode"])),
        "device": f"{device.platform}:{device.device_kind}",
    }
    manifest = {
        "format_version": FORMAT_VERSION,
        "num_samples": int(len(arrays["episode"])),
        "horizon": cfg.horizon,
        "data_config": summary,
        "tasks": [
            {"suite": t.suite, "name": t.name, "instruction": t.instruction, "num_episodes": int(k)}
            for t, k in zip(tasks, kept, strict=True)
        ],
        "created_by": f"mjx_cf.data {which}",
    }
    path = save_dataset(out, arrays, manifest, overwrite=overwrite)
    return path, summary
