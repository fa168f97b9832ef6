"""One factor per branch on a trained model's b, fitted on validation scenes, and the coverage it
gives on the test and hard splits (post-hoc recalibration, as temperature scaling for classifiers):

    python results/reference/probes/recalibrate.py RUN_FOLDER [N]   # at most N scenes of each split (default 500)

The factor (`laplace.recalibration_factor`, which every run's evaluation now also fits) minimises
the larger of |cov50 - 0.5| and |cov90 - 0.9| on the validation scenes (stage1, the run's own
validation stream): the two levels issue 9 names. It rescales b only, so it changes no ranking
(Spearman) and nothing the planner read. This script is for runs made before, from their checkpoint.
"""
import sys

import torch

from uniuncer_mini.evaluation.analysis import vertex_records
from uniuncer_mini.experiment.run import datasets, load_model
from uniuncer_mini.models.laplace import coverage, pit, recalibration_factor

torch.set_num_threads(2)
torch.set_grad_enabled(False)
cfg, model = load_model(sys.argv[1], "best.pt")
n = int(sys.argv[2]) if len(sys.argv) > 2 else 500
data = datasets(cfg, progress=False)
records = {split: vertex_records(model, {k: v[:n] for k, v in data[split].items()}) for split in ("val", "test", "hard")}


def covs(df, s: float) -> tuple[float, float]:
    u = pit(df.mu.to_numpy(), s * df.b.to_numpy(), df.y.to_numpy())
    return coverage(u, 0.5), coverage(u, 0.9)


for branch in records["val"]:
    val = records["val"][branch]
    s = recalibration_factor(val.mu, val.b, val.y)
    print(f"{branch}: factor {s:.3f} (fitted on {min(n, len(data['val']['raster']))} validation scenes)")
    for split in ("val", "test", "hard"):
        (a50, a90), (c50, c90) = covs(records[split][branch], 1.0), covs(records[split][branch], s)
        print(f"  {split:5s} cov50 / cov90 as trained {a50:.3f} / {a90:.3f}, recalibrated {c50:.3f} / {c90:.3f}")
