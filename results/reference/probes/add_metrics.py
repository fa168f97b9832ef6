"""Score finished run folders again with today's evaluation, from their checkpoint, and add to
metrics.json the metrics it did not have (those it had are kept as they are; per_scene.npz is
left alone): for runs made before a metric existed, e.g. the recalibration on both splits
(`*_recal_both`, stop 40).

    python results/reference/probes/add_metrics.py RUN_FOLDER [RUN_FOLDER ...]   # 2-3 min a paper run
"""
import json
import sys
from pathlib import Path

import torch

from uniuncer_mini.experiment.run import datasets, load_model, score
from uniuncer_mini.files import write_json

torch.set_num_threads(2)
for folder in map(Path, sys.argv[1:]):
    cfg, model = load_model(folder)
    new, _ = score(model, datasets(cfg, progress=False), cfg, progress=False)
    old = json.loads((folder / "metrics.json").read_text())
    added = sorted(set(new) - set(old))
    write_json(folder / "metrics.json", new | old)
    print(f"{folder}: added {len(added)} metrics:", ", ".join(added))
