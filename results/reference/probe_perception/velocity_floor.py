"""How well can anything that watches this world's sensor know an agent's velocity? Estimators
on moving cars (speed > 3 m/s) of the paper preset's test scenes, against the learned baseline:

    python results/reference/probe_perception/velocity_floor.py [RUN_FOLDER]

- from the true past centres (no noise): the last displacement over 0.5 s, and the least-squares
  slope of the 4 recorded frames: what the world's own dynamics (braking, turning) leave;
- from the centres as the sensor renders them (the mean of the 5 vertices, each with its own
  Laplace noise of the stored scale, an independent draw per frame as in observe._render): the
  same two estimators, and the slope of the last 3 frames (those the model's motion patch sees);
- the learned model (RUN_FOLDER, default the reference baseline of seed 0): its velocity head on
  the agents it matched within 1 m, by speed.
Mean norm of the error (m/s); writes velocity_floor.json beside this file."""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.experiment.run import load_model, test_split
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.matching import gather_matched

run = Path(sys.argv[1] if len(sys.argv) > 1 else "results/reference/main/runs/baseline__seed0")
torch.set_num_threads(1)
cfg, model = load_model(run, "last.pt")
data = test_split(cfg, progress=False)
rng = np.random.default_rng(0)
moving = (data["agent_class"] == 0) & (np.linalg.norm(data["agent_velocity"], axis=-1) > 3)
past, velocity, scale = data["agent_past"][moving][..., :2], data["agent_velocity"][moving], data["agent_scale"][moving]


def error(estimate):
    return float(np.linalg.norm(estimate - velocity, axis=-1).mean())


def last_step(p):
    return (p[:, -1] - p[:, -2]) / 0.5


def slope(p):
    t = 0.5 * np.arange(p.shape[1]); t = t - t.mean()
    return (p * t[None, :, None]).sum(1) / (t ** 2).sum()


rendered = past + rng.laplace(0.0, np.broadcast_to(scale[:, None], (len(scale), 4, 5, 2))).mean(2)
report = {"cars_moving": int(moving.sum()), "mean_speed": float(np.linalg.norm(velocity, axis=-1).mean()),
          "true_last_step": error(last_step(past)), "true_slope_4_frames": error(slope(past)),
          "rendered_last_step": error(last_step(rendered)), "rendered_slope_4_frames": error(slope(rendered)),
          "rendered_slope_3_frames": error(slope(rendered[:, 1:]))}

errors, speeds = [], []
with torch.no_grad():
    for start in range(0, len(data["raster"]), 50):
        batch = to_batch(data, slice(start, start + 50))
        out = model(batch)
        b, q, g, _ = gather_matched(out["agent_matches"], batch["agent_vertices"])
        near = (out["agent_vertices"][b, q, -1] - batch["agent_vertices"][b, g, -1]).norm(dim=-1) < 1.0
        car = batch["agent_class"][b, g] == 0
        b, q, g = b[near & car], q[near & car], g[near & car]
        errors.append((out["agent_velocity"][b, q] - batch["agent_velocity"][b, g]).norm(dim=-1).numpy())
        speeds.append(batch["agent_velocity"][b, g].norm(dim=-1).numpy())
errors, speeds = np.concatenate(errors), np.concatenate(speeds)
report["model_cars_moving"] = float(errors[speeds > 3].mean())
report["model_by_speed"] = {f"{lo}-{hi}": float(errors[(speeds >= lo) & (speeds < hi)].mean())
                            for lo, hi in ((0, 0.5), (0.5, 3), (3, 6), (6, 9), (9, 12), (12, 20))}
report["run"] = str(run)
Path(__file__).with_name("velocity_floor.json").write_text(json.dumps(report, indent=1) + "\n")
print(json.dumps(report, indent=1))
