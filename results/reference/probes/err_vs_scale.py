"""Per matched vertex of a trained full model, on the first N test scenes: Spearman of b, |error|
and range against the true scale, the same per element (its vertices' means), and mean |error|
and b per fifth of the true scale:

    python results/reference/probes/err_vs_scale.py RUN_FOLDER N [CHECKPOINT]   # default best.pt

The closing note's figures: main's full__seed0 with best.pt; the runs with readers with last.pt,
read after their perception stage (the planner stage leaves the perception as it is).
"""
import sys, numpy as np, pandas as pd, torch
from scipy.stats import spearmanr
from uniuncer_mini.experiment.run import load_model, test_split
from uniuncer_mini.evaluation.analysis import vertex_records
torch.set_num_threads(2)
torch.set_grad_enabled(False)
cfg, model = load_model(sys.argv[1], sys.argv[3] if len(sys.argv) > 3 else "best.pt")
test = test_split(cfg, progress=False)
test = {k: v[:int(sys.argv[2])] for k, v in test.items()}
rec = vertex_records(model, test)
for branch, df in rec.items():
    print(branch, len(df), "median |err| %.3f  median scale %.3f  median b %.3f" % (df.error.median(), df.scale.median(), df.b.median()))
    print("  spearman(b, scale) %.3f  (|err|, scale) %.3f  (b, |err|) %.3f  (range, scale) %.3f  (b, range) %.3f  (|err|, range) %.3f" % tuple(
        spearmanr(df[a], df[c]).statistic for a, c in (("b", "scale"), ("error", "scale"), ("b", "error"), ("range", "scale"), ("b", "range"), ("error", "range"))))
    el = df.groupby(["scene", "element"])[["b", "scale", "error", "range"]].mean()
    print("  per element (%d): spearman(b, scale) %.3f  (|err|, scale) %.3f  (b, |err|) %.3f  (range, scale) %.3f" % (
        len(el), *(spearmanr(el[a], el[c]).statistic for a, c in (("b", "scale"), ("error", "scale"), ("b", "error"), ("range", "scale")))))
    # per-bin of scale: mean |err| and mean b
    q = np.quantile(df.scale, [0, .2, .4, .6, .8, 1])
    for lo, hi in zip(q[:-1], q[1:]):
        m = (df.scale >= lo) & (df.scale <= hi)
        print("   scale %.2f-%.2f: mean|err| %.3f mean b %.3f" % (lo, hi, df.error[m].mean(), df.b[m].mean()))

# the map's error split along its line and across it (the tangent of the true line at each vertex),
# and how many matched elements lie off as a whole (mean error across the line over 0.5 m)
df = rec["map"]
wide = df.pivot_table(index=["scene", "element", "vertex"], columns="axis", values=["mu", "y", "scale"])
err = np.stack([wide["mu"][a] - wide["y"][a] for a in (0, 1)], -1)
true = np.stack([wide["y"][a] for a in (0, 1)], -1)
scale = wide["scale"][0].to_numpy()
tangent = np.zeros_like(true)
for rows in wide.groupby(level=[0, 1]).indices.values():  # each element's rows, in vertex order
    tangent[rows] = np.gradient(true[rows], axis=0)
tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-9)
along = np.abs((err * tangent).sum(-1))
across = np.abs(err[:, 0] * tangent[:, 1] - err[:, 1] * tangent[:, 0])
per_element = pd.Series(across, index=wide.index).groupby(level=[0, 1]).mean()
print("map along / across the line: median |err| %.3f / %.3f; spearman(|err|, scale) %.3f / %.3f; "
      "elements off by over 0.5 m across: %.1f %%" % (np.median(along), np.median(across), spearmanr(along, scale).statistic,
                                                      spearmanr(across, scale).statistic, 100 * (per_element > 0.5).mean()))
