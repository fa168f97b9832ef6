"""A sweep's rows re-scored on the test split from last.pt (the last epoch) beside best.pt (lowest
validation L2), the seeds 0-2 the sweep finished:

    python results/reference/probes/last_vs_best.py SWEEP ROW [ROW ...]
"""
import sys, json, torch
from pathlib import Path
from uniuncer_mini.experiment.run import load_model, test_split
from uniuncer_mini.evaluation.evaluate import evaluate
torch.set_num_threads(1)
sweep = Path(sys.argv[1]); rows = sys.argv[2:]
test = None
for row in rows:
    for s in range(3):
        d = sweep / "runs" / f"{row}__seed{s}"
        if not (d / "metrics.json").exists():
            continue
        cfg, model = load_model(d, "last.pt")
        if test is None:
            test = test_split(cfg, progress=False)
        m, _ = evaluate(model, test, speed=False)
        best = json.loads((d / "metrics.json").read_text())
        print(row, s, "best %.3f/%.3f" % (best["l2_avg"], best["col_avg"]), "last %.3f/%.3f" % (m["l2_avg"], m["col_avg"]), flush=True)
