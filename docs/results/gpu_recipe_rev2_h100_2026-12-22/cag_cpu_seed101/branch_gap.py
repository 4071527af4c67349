"""How far apart are the VLA's chunks under the CF instruction, the layout's training instruction and
the null instruction, at a suite's initial states (default CF-Spatial; an in-domain suite's "CF"
instruction is its own)? (CAG amplifies a_cond - a_uncond.)  python branch_gap.py POLICY [SUITE]"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_cf.env.env import Env
from mjx_cf.guidance.cag import null_tokens_like
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies import model as model_lib
from mjx_cf.policies.tokenizer import tokenize_batch
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite, in_domain_tasks

policy = sys.argv[1]
config, graphdef, params = ckpt.load_policy(policy)
tasks = get_suite(sys.argv[2] if len(sys.argv) > 2 else "libero_cf_spatial")
scene = C.build_scene(C.bucket_key(tasks[0]))
env = Env(scene)
stacked = C.stack_params([C.task_params(scene, t, i, None) for i, t in enumerate(tasks)])
train_instr = [in_domain_tasks(t.layout)[0].instruction for t in tasks]
cf = tokenize_batch([t.instruction for t in tasks], config.vocab_size, config.max_tokens)
tr = tokenize_batch(train_instr, config.vocab_size, config.max_tokens)
null = np.asarray(null_tokens_like(jnp.asarray(cf)))
keys = jax.random.split(jax.random.PRNGKey(101), len(tasks))
obs = jax.jit(jax.vmap(lambda p, k: env.observe(env.reset(p, k))))(stacked, keys)
f = jax.jit(lambda tok: model_lib.apply_chunk(graphdef, params, obs, tok, jax.random.PRNGKey(0)))
a_cf, a_tr, a_null = (np.asarray(f(jnp.asarray(t)))[..., :3] for t in (cf, tr, null))


def gap(a, b):  # mean over the chunk of the translation difference, per task
    return np.linalg.norm(a - b, axis=-1).mean(-1)


print(policy, tasks[0].suite)
print(
    "per task |a_cf - a_null|, |a_train - a_null|, |a_cf - a_train|, |a_null| (translation, chunk mean)"
)
for i, t in enumerate(tasks):
    print(
        f"{i:2d} {gap(a_cf, a_null)[i]:.3f} {gap(a_tr, a_null)[i]:.3f} {gap(a_cf, a_tr)[i]:.3f} {np.linalg.norm(a_null[i], axis=-1).mean():.3f}  {t.instruction[:50]}"
    )
print(
    "mean",
    gap(a_cf, a_null).mean().round(3),
    gap(a_tr, a_null).mean().round(3),
    gap(a_cf, a_tr).mean().round(3),
    np.linalg.norm(a_null, axis=-1).mean().round(3),
)
