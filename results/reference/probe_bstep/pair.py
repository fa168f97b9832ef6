"""Paired bootstrap of row A against row B of one sweep folder, seeds 0-2 pooled, stage1 and hard split:

    python results/reference/probe_bstep/pair.py SWEEP ROW_A ROW_B
"""
import sys
from pathlib import Path
import numpy as np
from uniuncer_mini.evaluation.tables import paired_bootstrap, per_scene_averages
sweep, a, b = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
for prefix in ("", "hard_"):
    A = [per_scene_averages(sweep / "runs" / f"{a}__seed{s}", prefix) for s in (0, 1, 2)]
    B = [per_scene_averages(sweep / "runs" / f"{b}__seed{s}", prefix) for s in (0, 1, 2)]
    for m in ("l2_avg", "col_avg"):
        r = paired_bootstrap(np.stack([x[m] for x in A]), np.stack([x[m] for x in B]))
        print(prefix or "stage1", m, "%+.1f [%+.1f, %+.1f]" % r)
