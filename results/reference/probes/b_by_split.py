"""Does a trained model's b tell the hard split from stage1? Per split (stage1 validation, hard
validation, test, hard test) and branch: the median b, |error| and true scale per matched vertex
and axis, and Spearman(b, true scale); then the coverage of the 50 / 90 % intervals on test and
hard with b as trained, times the stage1 factor (`_recal`) and times the factor fitted on both
validation splits (`_recal_both`, laplace.joint_recalibration_factor):

    python results/reference/probes/b_by_split.py RUN_FOLDER [N]   # at most N scenes of each split (default 1000)
"""
import sys

import numpy as np
import torch
from scipy.stats import spearmanr

from uniuncer_mini.evaluation.analysis import vertex_records
from uniuncer_mini.experiment.run import datasets, load_model
from uniuncer_mini.models.laplace import coverage, joint_recalibration_factor, pit, recalibration_factor

torch.set_num_threads(2)
torch.set_grad_enabled(False)
cfg, model = load_model(sys.argv[1])
n = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
data = datasets(cfg, progress=False)
splits = ("val", "val_hard", "test", "hard")
records = {s: vertex_records(model, {k: v[:n] for k, v in data[s].items()}) for s in splits}


def triple(df):
    return df.mu.to_numpy(), df.b.to_numpy(), df.y.to_numpy()


def covs(df, factor: float) -> str:
    mu, b, y = triple(df)
    u = pit(mu, factor * b, y)
    return f"{coverage(u, 0.5):.3f} / {coverage(u, 0.9):.3f}"


for branch in records["val"]:
    print(f"{branch}:")
    for s in splits:
        df = records[s][branch]
        print(f"  {s:8s} median b {df.b.median():.3f}, |error| {np.abs(df.y - df.mu).median():.3f}, "
              f"true scale {df.scale.median():.3f} m; Spearman(b, scale) {spearmanr(df.b, df.scale).statistic:.3f}")
    stage1 = recalibration_factor(*triple(records["val"][branch]))
    both = joint_recalibration_factor([triple(records["val"][branch]), triple(records["val_hard"][branch])])
    for s in ("test", "hard"):
        df = records[s][branch]
        print(f"  {s:8s} cov50 / cov90 as trained {covs(df, 1.0)}, x {stage1:.3f} (stage1) {covs(df, stage1)}, "
              f"x {both:.3f} (both splits) {covs(df, both)}")
