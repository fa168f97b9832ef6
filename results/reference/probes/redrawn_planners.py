"""main's baseline with its planners drawn again: the planner stage retrained from a fresh
initialisation (seed + 100) on each run's frozen perception, against main's run of the same seed,
paired over its 3 000 test scenes:

    for s in 0 1 2; do ln -sfn $PWD/results/reference/main/runs/baseline__seed$s /tmp/main_baseline__seed$s
        python results/reference/probe_perception/planner_probe.py /tmp/main_baseline__seed$s as_is; done   # 710-723 s each, 1 thread
    python results/reference/probes/redrawn_planners.py 0 1 2
"""
import sys
from pathlib import Path

import numpy as np

from uniuncer_mini.evaluation.tables import format_change, paired_bootstrap, per_scene_averages

redrawn_l2, main_l2 = [], []
for seed in sys.argv[1:]:
    redrawn = per_scene_averages(Path(f"results/reference/probe_perception/main_baseline__seed{seed}_as_is"))
    main = per_scene_averages(Path(f"results/reference/main/runs/baseline__seed{seed}"))
    cells = [format_change(*paired_bootstrap(redrawn[m][None], main[m][None])) for m in ("l2_avg", "col_avg")]
    redrawn_l2.append(redrawn["l2_avg"].mean())
    main_l2.append(main["l2_avg"].mean())
    print(f"seed {seed}: redrawn {redrawn['l2_avg'].mean():.3f} / {redrawn['col_avg'].mean():.3f}, "
          f"main {main['l2_avg'].mean():.3f} / {main['col_avg'].mean():.3f}; change L2 {cells[0]}, col {cells[1]}")
if len(redrawn_l2) > 1:
    print(f"L2 avg over seeds: redrawn {np.mean(redrawn_l2):.3f} ± {np.std(redrawn_l2, ddof=1):.3f}, "
          f"main {np.mean(main_l2):.3f} ± {np.std(main_l2, ddof=1):.3f}")
