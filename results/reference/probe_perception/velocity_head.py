"""Where the learned velocity head loses against the velocity sensor: on the first 300 test scenes
of a run, over the agents its queries are matched to (the losses' Hungarian matching), the error
norm (m/s) of the head, of `model.velocity_readout` at the predicted centre, and of the sensor's
own measurement; how far the predicted centre lies from the rendered and the true centre; per class;
and how often the readout finds a reading.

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
rows = []
with torch.no_grad():
    for start in range(0, 300, 50):
        batch = to_batch(test, slice(start, start + 50))
        out = model(batch)
        b, q, g, _ = gather_matched(out["agent_matches"])
        xy = out["agent_box"][..., :2]
        readout = velocity_readout(batch["raster"], xy)
        read = readout[..., :2] * VELOCITY_UNIT
        true = batch["agent_velocity"][b, g]
        rows.append(np.stack([(out["agent_velocity"][b, q] - true).norm(dim=-1).numpy(),
                              (read[b, q] - true).norm(dim=-1).numpy(),
                              (batch["agent_velocity_measured"][b, g] - true).norm(dim=-1).numpy(),
                              (xy[b, q] - batch["agent_noisy"][b, g, 4]).norm(dim=-1).numpy(),
                              (xy[b, q] - batch["agent_box"][b, g, :2]).norm(dim=-1).numpy(),
                              batch["agent_class"][b, g].numpy(), readout[b, q, 2].numpy()], 1))
head, read, measured, off_rendered, off_true, cls, found = np.concatenate(rows).T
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
found = found > 0
print(f"  the readout finds a reading for {found.mean():.3f} of agents: readout mean there {read[found].mean():.3f}, "
      f"head mean there {head[found].mean():.3f}, elsewhere {head[~found].mean():.3f}")
