"""The scripted expert on one task, N seeded trials (the check's rollout): success and grounding."""

import sys

import numpy as np

from mjx_cf.evaluate.rollout import RolloutConfig
from mjx_cf.evaluate.runner import Evaluator, make_trials
from mjx_cf.expert import expert
from mjx_cf.scenes.registry import get_suite

suite, idx, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
task = get_suite(suite)[idx]
(batch,) = make_trials([task], n, (1.0,))
ev = Evaluator(batch, RolloutConfig(max_steps=task.max_steps), seed=0, expert_row=0)
m = ev.run_chunk(None, np.arange(n), n)
ok = np.asarray(m.faithful_success)
print(
    f"{expert.__file__} revision {getattr(expert, 'REVISION', 1)}: {suite}/{idx} {task.instruction!r}: "
    f"success {ok.sum()}/{n}, faithful grounding {np.asarray(m.faithful_grounding).sum()}/{n}; failed trials {np.flatnonzero(~ok).tolist()}"
)
