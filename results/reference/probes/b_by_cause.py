"""b against the true scale by cause, per branch and split, of a trained model with Laplace heads,
on the first N scenes of the test split and of the hard split (vertex_records' causes: worn paint,
occlusion, the far side, a stage2 artefact, else range only):

    python results/reference/probes/b_by_cause.py RUN_FOLDER N [CHECKPOINT]   # default best.pt

Per cause: matched vertex-axes, median true scale, median b, median |error|, Spearman(b, scale).
"""
import sys

import torch
from scipy.stats import spearmanr

from uniuncer_mini.evaluation.analysis import vertex_records
from uniuncer_mini.experiment.run import hard_split, load_model, test_split

torch.set_num_threads(2)
torch.set_grad_enabled(False)
cfg, model = load_model(sys.argv[1], sys.argv[3] if len(sys.argv) > 3 else "best.pt")
n = int(sys.argv[2])
for split, data in (("stage1", test_split(cfg, progress=False)), ("hard", hard_split(cfg, progress=False))):
    records = vertex_records(model, {k: v[:n] for k, v in data.items()})
    for branch, df in records.items():
        for cause, part in [("all", df)] + list(df.groupby("cause")):
            print(f"{split:6s} {branch:5s} {cause:12s} n {len(part):6d}  scale {part.scale.median():.3f}  "
                  f"b {part.b.median():.3f}  |err| {part.error.median():.3f}  "
                  f"spearman(b, scale) {spearmanr(part.b, part.scale).statistic:.3f}")
