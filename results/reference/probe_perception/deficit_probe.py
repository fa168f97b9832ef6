"""Which perception deficit costs the learned baseline its plans: retrain only the planner stage
of a finished learned run on its frozen perception (last.pt), reading the decoded elements only
(what an instrument row reads), with parts of them replaced by the truth of their matched
ground-truth element (the same Hungarian matching as the losses), and score it on the run's
test and hard scenes:

    python results/reference/probe_perception/deficit_probe.py RUN_FOLDER VARIANT

VARIANT is a "+"-joined list of what the truth replaces ("decoded": nothing, the control):
  classes   matched queries get their true class with probability 1, unmatched ones "no object"
            (precision 1; recall: every true element that found a query)
  velocity  matched agents get their true velocity
  vertices  matched map elements and agents get their true vertices (map_vertices, agent_vertices:
            of one branch only)
Writes results/reference/probe_perception/<run>_deficit_<variant>/ (metrics.json, per_scene.npz)."""
import sys
import time
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.evaluation.evaluate import evaluate
from uniuncer_mini.experiment.run import datasets, evaluate_hard, load_model
from uniuncer_mini.experiment.train import train
from uniuncer_mini.files import write_json
from uniuncer_mini.models.matching import gather_matched
from uniuncer_mini.models.model import make_planner
from uniuncer_mini.models.planner import AGENT_CLASSES, MAP_CLASSES, one_hot_prob

PARTS = ("classes", "velocity", "vertices", "map_vertices", "agent_vertices")
run, variant = Path(sys.argv[1]), sys.argv[2]
parts = [] if variant == "decoded" else variant.split("+")
if any(p not in PARTS for p in parts):
    sys.exit(f"VARIANT: 'decoded' or a '+'-joined subset of {PARTS}, got {variant!r}")
torch.set_num_threads(1)
cfg, model = load_model(run, "last.pt")          # perception is frozen in stage 2: last.pt holds stage 1's
data = datasets(cfg, progress=False)
torch.manual_seed(cfg.seed + 100)
model.planner = make_planner(model.cfg, model.planner.anchors, temporal=False)


def with_truth(p: dict, matches, true_class, true_vertices, n_classes, vertex_key, prob_key, branch, batch_velocity=None):
    b, q, g, (vertices,) = gather_matched(matches, true_vertices)
    if "classes" in parts:
        prob = one_hot_prob(torch.full(p[prob_key].shape[:2], -1), n_classes)
        prob[b, q] = one_hot_prob(true_class[b, g][:, None], n_classes)[:, 0]
        p[prob_key] = prob
    if "vertices" in parts or f"{branch}_vertices" in parts:
        p[vertex_key] = p[vertex_key].clone()
        p[vertex_key][b, q] = vertices.to(p[vertex_key])
    if batch_velocity is not None and "velocity" in parts:
        p["agent_velocity"] = p["agent_velocity"].clone()
        p["agent_velocity"][b, q] = batch_velocity[b, g].to(p["agent_velocity"])


def planner_inputs(batch, out=None):
    if out is None:
        out = model._perceive(batch["raster"])
    if "map_matches" not in out:
        model._match(out, batch)
    p = {k: v for k, v in model.perception(out, batch).items() if k not in ("map_query", "agent_query")}
    with_truth(p, out["map_matches"], batch["map_class"], batch["map_points"], MAP_CLASSES, "map_points", "map_prob", "map")
    with_truth(p, out["agent_matches"], batch["agent_class"], batch["agent_vertices"], AGENT_CLASSES,
               "agent_vertices", "agent_prob", "agent", batch["agent_velocity"])
    return {"perception": p, "ego_status": batch["ego_status"], "temporal": None}


model.planner_inputs = planner_inputs
schedule = dict(cfg.schedule, epochs=0)
out = Path("results/reference/probe_perception") / f"{run.name}_deficit_{variant}"
out.mkdir(parents=True, exist_ok=True)
t0 = time.perf_counter()
train(model, data["train"], data["val"], schedule, cfg.seed, None, "cpu", False, data["planner"])
metrics, per_scene = evaluate(model, data["test"], speed=False)  # the latency pass has no ground truth to match
hm, hp = evaluate_hard(model, data["hard"]); metrics.update(hm); per_scene.update(hp)
metrics["train_s"] = time.perf_counter() - t0
metrics["variant"] = variant
write_json(out / "config.json", cfg.to_dict())  # the source run's config: what the perception was trained with
np.savez_compressed(out / "per_scene.npz", **per_scene)
write_json(out / "metrics.json", metrics)
print(run.name, variant, round(metrics["l2_avg"], 3), round(metrics["col_avg"], 3), round(metrics["train_s"]))
