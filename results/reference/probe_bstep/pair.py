"""Row A of one sweep against row B of the same or another sweep (the same world and test scenes),
the tables' paired bootstrap over test scenes, the seeds both finished pooled, stage1 and hard split:

    python results/reference/probe_bstep/pair.py SWEEP ROW_A ROW_B [SWEEP_OF_B]
"""
import sys
from pathlib import Path

import numpy as np

from uniuncer_mini.evaluation.tables import HARD_PREFIX, load_sweep, paired_bootstrap, per_scene_averages

sweep_a, a, b = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
sweep_b = Path(sys.argv[4]) if len(sys.argv) > 4 else sweep_a
(info_a, runs_a), (info_b, runs_b) = load_sweep(sweep_a), load_sweep(sweep_b)
seeds = sorted(set(runs_a.seed[runs_a.row == a]) & set(runs_b.seed[runs_b.row == b]))  # finished runs only
for prefix in ("", HARD_PREFIX):
    ours = [per_scene_averages(sweep_a / "runs" / f"{a}__seed{s}", prefix) for s in seeds]
    theirs = [per_scene_averages(sweep_b / "runs" / f"{b}__seed{s}", prefix) for s in seeds]
    for m in ("l2_avg", "col_avg"):
        change = paired_bootstrap(np.stack([o[m] for o in ours]), np.stack([t[m] for t in theirs]))
        print(prefix or "stage1", m, "%+.1f [%+.1f, %+.1f]" % change, f"(seeds {seeds})")
