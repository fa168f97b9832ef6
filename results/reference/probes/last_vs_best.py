"""A sweep's rows on the test split from both checkpoints, best.pt (lowest validation L2) and
last.pt (the last epoch): the one each run was scored with (RunConfig.checkpoint) read from its
metrics.json, the other scored here; then, per row, the mean and s.d. over the seeds of each:

    python results/reference/probes/last_vs_best.py SWEEP ROW [ROW ...]
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.evaluation.evaluate import evaluate
from uniuncer_mini.experiment.run import load_model, test_split

torch.set_num_threads(1)
sweep, rows = Path(sys.argv[1]), sys.argv[2:]
test = None
for row in rows:
    per_checkpoint = {"best": [], "last": []}
    for d in sorted((sweep / "runs").glob(f"{row}__seed*")):
        if not (d / "metrics.json").exists() or not (d / "best.pt").exists():
            print(d.name, "skipped: unfinished, or its checkpoints are not here (a copied folder)")
            continue
        scored = json.loads((d / "metrics.json").read_text())
        cfg_scored = json.loads((d / "config.json").read_text()).get("checkpoint", "best")
        other = "last" if cfg_scored == "best" else "best"
        cfg, model = load_model(d, f"{other}.pt")
        if test is None:
            test = test_split(cfg, progress=False)
        rescored, _ = evaluate(model, test, speed=False)
        per_checkpoint[cfg_scored].append((scored["l2_avg"], scored["col_avg"]))
        per_checkpoint[other].append((rescored["l2_avg"], rescored["col_avg"]))
        print(d.name, " ".join(f"{k} {v[-1][0]:.3f}/{v[-1][1]:.3f}" for k, v in per_checkpoint.items()),
              f"(scored with {cfg_scored})", flush=True)
    for k, v in per_checkpoint.items():
        if v:
            a = np.array(v)
            print(f"{row} {k}: L2 {a[:, 0].mean():.3f} ± {a[:, 0].std(ddof=1) if len(a) > 1 else 0:.3f}, "
                  f"col {a[:, 1].mean():.3f} ± {a[:, 1].std(ddof=1) if len(a) > 1 else 0:.3f} ({len(a)} seeds)")
