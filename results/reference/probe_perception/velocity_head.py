"""Where the learned velocity head loses against the velocity sensor: on the first 300 test scenes
of a run, over the agents its queries are matched to (the losses' Hungarian matching), the error
norm (m/s) of the head, of `model.velocity_readout` at the predicted centre, and of the sensor's
own measurement; how far the predicted centre lies from the rendered and the true centre; per class;
and what the readout alone would give with a wider window (the model is trained with READOUT = 5).

    python results/reference/probe_perception/velocity_head.py results/reference/main/runs/full__seed1
"""
import sys

import numpy as np
import torch

from uniuncer_mini.experiment.run import datasets, load_model
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.model import VELOCITY_UNIT, velocity_readout
from uniuncer_mini.models.matching import gather_matched

torch.set_num_threads(1)
cfg, model = load_model(sys.argv[1])
test = datasets(cfg, progress=False)["test"]
rows, windows = [], {w: [] for w in (5, 7, 9, 11)}
with torch.no_grad():
    for start in range(0, 300, 50):
        batch = to_batch(test, slice(start, start + 50))
        out = model(batch)
        b, q, g, _ = gather_matched(out["agent_matches"])
        xy = out["agent_box"][..., :2]
        patches = model.motion_patch.patches(batch["raster"], xy)
        read = velocity_readout(patches).unflatten(0, xy.shape[:2]) * VELOCITY_UNIT
        true = batch["agent_velocity"][b, g]
        for w in windows:
            wide = velocity_readout(patches, w).unflatten(0, xy.shape[:2]) * VELOCITY_UNIT
            windows[w].append((wide[b, q] - true).norm(dim=-1).numpy())
        rows.append(np.stack([(out["agent_velocity"][b, q] - true).norm(dim=-1).numpy(),
                              (read[b, q] - true).norm(dim=-1).numpy(),
                              (batch["agent_velocity_measured"][b, g] - true).norm(dim=-1).numpy(),
                              (xy[b, q] - batch["agent_noisy"][b, g, 4]).norm(dim=-1).numpy(),
                              (xy[b, q] - batch["agent_box"][b, g, :2]).norm(dim=-1).numpy(),
                              batch["agent_class"][b, g].numpy()], 1))
head, read, measured, off_rendered, off_true, cls = np.concatenate(rows).T
quantiles = [0.25, 0.5, 0.75, 0.9]
print(f"{len(head)} matched agents; mean and quantiles {quantiles}")
for name, x in (("head (m/s)", head), ("readout at the predicted centre", read), ("sensor's measurement", measured),
                ("predicted - rendered centre (m)", off_rendered), ("predicted - true centre (m)", off_true)):
    print(f"  {name:32s} {x.mean():.3f}  {np.quantile(x, quantiles).round(3)}")
for c, name in enumerate(("car", "truck", "cyclist", "pedestrian", "obstacle")):
    sel = cls == c
    print(f"  {name:10s} {sel.sum():4d}: head mean {head[sel].mean():.3f}, readout median {np.median(read[sel]):.3f}, "
          f"measured mean {measured[sel].mean():.3f}")
near = off_rendered < 0.75
print(f"  predicted centre within a pixel of the rendered one: {near.mean():.3f} of agents, head mean there "
      f"{head[near].mean():.3f}, elsewhere {head[~near].mean():.3f}")
for w, errors in windows.items():
    e = np.concatenate(errors)
    print(f"  readout alone, {w:2d} x {w:2d} window: mean {e.mean():.3f}, quantiles {np.quantile(e, quantiles).round(3)}")
