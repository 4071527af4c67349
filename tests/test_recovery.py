"""Recovery demos (`demos.Takeover`): a policy drives an episode's first steps, then the expert.

The expert-alone rollout compiles once in a module-scoped fixture; each takeover run compiles
the expert-after-the-bundled-VLA rollout (two runs), the refusals compile nothing.
"""

from __future__ import annotations

import numpy as np
import pytest

from mjx_cf.data import demos
from mjx_cf.evaluate.sweep import bundled_path
from mjx_cf.policies import checkpoint as ckpt
from mjx_cf.policies.tokenizer import tokenize_batch
from mjx_cf.scenes import compile as C
from mjx_cf.scenes.registry import get_suite

STEPS = 70


@pytest.fixture(scope="module")
def case():
    task = get_suite("libero_spatial")[0]
    scene = C.build_scene(C.bucket_key(task))
    cfg = demos.DataConfig(batch=2, episode_steps=STEPS)
    config, graphdef, params = ckpt.load_policy(bundled_path("vla", "l1"))
    tokens = tokenize_batch([task.instruction], config.vocab_size, config.max_tokens)

    def run(takeover=None):
        return demos.generate(scene, [task], [2], cfg, steps=STEPS, takeover=takeover)

    def takeover(lo, hi):
        return demos.Takeover(graphdef, params, tokens, lo, hi)

    plain = run()
    return run, takeover, plain


def test_a_takeover_at_step_zero_is_the_expert_demo(case):
    run, takeover, plain = case
    assert plain["kept_per_task"][0] == 2  # the expert solves this task: something to compare
    got = run(takeover(0, 0))
    assert got.keys() == plain.keys()
    for k in plain:
        np.testing.assert_array_equal(got[k], plain[k], err_msg=k)


def test_the_expert_part_starts_where_the_policy_left_the_scene(case):
    run, takeover, plain = case
    k = 12
    got = run(takeover(k, k))
    assert got["kept_per_task"][0] == 2  # the expert finishes what the VLA began
    assert got["policy_done_per_task"][0] == 0 == plain["policy_done_per_task"][0]
    for e in np.unique(got["episode"]):
        mine = got["episode"] == e
        theirs = plain["episode"] == e
        # recorded from step k on: the gripper is where the VLA's 12 steps put it, not the expert's
        first = got["proprio"][mine][0]
        assert not np.array_equal(first, plain["proprio"][theirs][k])
        assert not np.array_equal(first, plain["proprio"][theirs][0])
        # the labels are still the expert's chunks of one action sequence (each sample's chunk is
        # the previous one shifted by a step), masked past the episode end
        acts = got["actions"][mine]
        np.testing.assert_array_equal(acts[1:, :-1], acts[:-1, 1:])
        assert got["action_mask"][mine][0].all() and not got["action_mask"][mine][-1, 1:].any()


def test_a_takeover_past_the_episode_is_refused(case):
    run, takeover, _ = case
    with pytest.raises(ValueError, match=r"takeover steps \[10, 70\] must lie in \[0, 69\]"):
        run(takeover(10, STEPS))
    with pytest.raises(ValueError, match="must lie in"):
        run(takeover(5, 4))
