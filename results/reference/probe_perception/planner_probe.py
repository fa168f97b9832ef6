"""Retrain only the planner stage of a finished learned run on its frozen perception (from its
last.pt), with the planner's inputs changed, and score it on the run's test and hard scenes:

    python results/reference/probe_perception/planner_probe.py RUN_FOLDER VARIANT

VARIANT: as_is (a control: the same inputs, another initialisation), no_queries (no decoder
queries), no_temporal (no temporal features), no_queries_no_temporal (the decoded elements only,
what an instrument row reads; planner_reads="decoded" trains a model that way from the start).
Writes results/reference/probe_perception/<run>_<variant>/ (metrics.json, per_scene.npz)."""
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.evaluation.evaluate import evaluate
from uniuncer_mini.experiment.run import datasets, evaluate_hard, load_model
from uniuncer_mini.experiment.train import train
from uniuncer_mini.files import write_json
from uniuncer_mini.models.model import make_planner

run, variant = Path(sys.argv[1]), sys.argv[2]
torch.set_num_threads(1)
cfg, model = load_model(run, "last.pt")          # perception is frozen in stage 2: last.pt holds stage 1's
data = datasets(cfg, progress=False)
torch.manual_seed(cfg.seed + 100)
model.planner = make_planner(model.cfg, model.planner.anchors, temporal="no_temporal" not in variant)
original = model.planner_inputs
def planner_inputs(batch, out=None):
    inputs = original(batch, out)
    if "no_queries" in variant:
        inputs["perception"] = {k: v for k, v in inputs["perception"].items() if k not in ("map_query", "agent_query")}
    if "no_temporal" in variant:
        inputs["temporal"] = None
    return inputs
model.planner_inputs = planner_inputs
schedule = dict(cfg.schedule, epochs=0)
out = Path("results/reference/probe_perception") / f"{run.name}_{variant}"
out.mkdir(parents=True, exist_ok=True)
t0 = time.perf_counter()
summary = train(model, data["train"], data["val"], schedule, cfg.seed, None, "cpu", False, data["planner"])
metrics, per_scene = evaluate(model, data["test"])
hm, hp = evaluate_hard(model, data["hard"]); metrics.update(hm); per_scene.update(hp)
metrics["train_s"] = time.perf_counter() - t0
write_json(out / "config.json", cfg.to_dict())  # the source run's config: what the perception was trained with
np.savez_compressed(out / "per_scene.npz", **per_scene)
write_json(out / "metrics.json", metrics)
print(variant, round(metrics["l2_avg"], 3), round(metrics["col_avg"], 3), round(metrics["train_s"]))
