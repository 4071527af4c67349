"""Both arms' in-domain LIBERO-Goal sweep in one process (the second reuses the first's program)."""

import os
import time

from mjx_cf import sweep

COMMON = ["--suite", "libero_goal", "--trials", "5", "--guidance", "none", "--seed", "101"]
for arm in ("r1", "r2"):
    while not os.path.exists(f"/work/s27/run_{arm}/checkpoints/3000/metadata"):
        time.sleep(10)  # the two trainings ran beside this
    time.sleep(5)
    print(f"=== arm {arm}", flush=True)
    rc = sweep.main(COMMON + ["--policy", f"/work/s27/run_{arm}", "--out", f"/work/s27/eval_{arm}"])
    print(f"=== arm {arm} rc={rc}", flush=True)
