"""How much of the planner stage's spread is the choice of weights: retrain only the planner stage
of a finished learned run on its frozen perception (its last.pt), as the runner does (the same
schedule, a new initialisation), and score three planners of that one training on the run's
test and hard scenes:

  best  the epoch with the lowest validation L2 (300 scenes): what the runner keeps
  last  the weights after the last step
  ema   an exponential moving average of the weights over the steps (decay DECAY per step;
        torch.optim.swa_utils.AveragedModel), the averaging that SWA / Polyak use to cancel
        the noise of the last steps

    python results/reference/probe_perception/planner_average_probe.py RUN_FOLDER [DECAY]

Writes results/reference/probe_perception/planner_average/<run>.json."""
import json
import sys
import time
from pathlib import Path

import torch
from torch.optim.optimizer import register_optimizer_step_post_hook
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from uniuncer_mini.evaluation.evaluate import evaluate
from uniuncer_mini.experiment.run import datasets, evaluate_hard, load_model
from uniuncer_mini.experiment.train import train
from uniuncer_mini.files import write_json
from uniuncer_mini.models.model import make_planner

run = Path(sys.argv[1])
decay = float(sys.argv[2]) if len(sys.argv) > 2 else 0.999
torch.set_num_threads(1)
cfg, model = load_model(run, "last.pt")          # perception is frozen in stage 2: last.pt holds stage 1's
data = datasets(cfg, progress=False)
torch.manual_seed(cfg.seed + 100)
model.planner = make_planner(model.cfg, model.planner.anchors, temporal=model.temporal_encoder is not None)
average = AveragedModel(model.planner, multi_avg_fn=get_ema_multi_avg_fn(decay))
last = {}


def after_step(optimiser, args, kwargs):
    """Every optimiser step of the planner stage (the only stage here: epochs=0) updates the average."""
    average.update_parameters(model.planner)
    last["state"] = {k: v.detach().clone() for k, v in model.planner.state_dict().items()}


hook = register_optimizer_step_post_hook(after_step)
t0 = time.perf_counter()
train(model, data["train"], data["val"], dict(cfg.schedule, epochs=0), cfg.seed, None, "cpu", False, data["planner"])
hook.remove()
results = {"run": str(run), "decay": decay, "train_s": time.perf_counter() - t0}
for name, state in (("best", None), ("last", last["state"]), ("ema", average.module.state_dict())):
    if state is not None:
        model.planner.load_state_dict(state)
    metrics, _ = evaluate(model, data["test"])
    hard, _ = evaluate_hard(model, data["hard"])
    results[name] = {k: metrics[k] for k in ("l2_avg", "col_avg")} | {k: hard[k] for k in ("hard_l2_avg", "hard_col_avg")}
    print(run.name, name, json.dumps(results[name]))
out = Path("results/reference/probe_perception/planner_average") / f"{run.name}.json"
out.parent.mkdir(parents=True, exist_ok=True)
write_json(out, results)
