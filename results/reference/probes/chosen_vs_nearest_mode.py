"""Where an ensemble's planners lose: per planner, the mean distance (m, over the 6 waypoints and
the scenes) from the expert of the mode it chooses (top score among its command's modes) and of
its nearest mode, and how often the two are the same; on the test scenes and on the first 3 000
training scenes. The training loss rewards the nearest mode and its score; the tables score the
chosen one.

    python results/reference/probes/chosen_vs_nearest_mode.py RUN [RUN ...]    # instrument runs
"""
import sys
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.experiment.run import datasets, load_model
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
SCENES, BATCH = 3000, 250


def mode_errors(model, data: dict) -> list[dict]:
    """Per planner of the ensemble: the chosen and the nearest mode's distance, and their agreement, per scene."""
    members = [{"chosen": [], "nearest": [], "agree": []} for _ in model.planner.members]
    with torch.no_grad():
        for start in range(0, len(data["raster"]), BATCH):
            batch = to_batch(data, slice(start, start + BATCH), keys=model.batch_keys)
            out = model.planner(**model.planner_inputs(batch))
            scene, command = torch.arange(len(batch["command"])), batch["command"].long()
            expert = batch["ego_future"][:, None, :, :2]
            for member, o in zip(members, out["members"]):
                err = (o["trajectories"][scene, command] - expert).norm(dim=-1).mean(-1)   # (B, K modes)
                top = o["mode_logits"][scene, command].argmax(-1)
                member["chosen"].append(err[scene, top].numpy())
                member["nearest"].append(err.min(-1).values.numpy())
                member["agree"].append((top == err.argmin(-1)).numpy())
    return [{k: np.concatenate(v).mean() for k, v in m.items()} for m in members]


for run in map(Path, sys.argv[1:]):
    cfg, model = load_model(run)
    data = datasets(cfg, progress=False)
    for split, scenes in (("test", data["test"]), ("train", {k: v[:SCENES] for k, v in data["planner"].items()})):
        print(run.name, split, " | ".join(f"chosen {m['chosen']:.3f} nearest {m['nearest']:.3f} agree {m['agree']:.2f}"
                                          for m in mode_errors(model, scenes)), flush=True)
