"""Has a sensor instrument planner learned its training scenes' noise draw by heart? Its metrics
on the first 3 000 of its training scenes with the draw it trained on, with a fresh draw of the
sensor's noise (planner.redraw_sensor_noise's law, from the true b), and on the test scenes. A
planner that learned how far a vertex with a given b may be off does as well on a fresh draw of
a scene it knows; one that learned the draw itself does worse.

    python results/reference/probes/train_test_gap.py RUN [RUN ...]    # sensor instrument runs
"""
import sys
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.evaluation.evaluate import evaluate
from uniuncer_mini.experiment.run import datasets, load_model
from uniuncer_mini.models.planner import REDRAW_KEYS, redraw_sensor_noise

torch.set_num_threads(1)
SCENES = 3000


def fresh_draw(data: dict, velocity_noise: float, seed: int = 0) -> dict:
    """The scenes with the sensor's noise drawn anew, by the redraw fresh_noise trains on."""
    torch.manual_seed(seed)
    truth = {k: torch.as_tensor(data[k]) for k in REDRAW_KEYS}
    fresh = redraw_sensor_noise({}, truth, velocity_noise)
    stored = {"map_points": "map_noisy", "agent_vertices": "agent_noisy", "agent_velocity": "agent_velocity_measured"}
    return data | {stored[k]: v.numpy().astype(data[stored[k]].dtype) for k, v in fresh.items()}


for run in map(Path, sys.argv[1:]):
    cfg, model = load_model(run)
    data = datasets(cfg, progress=False)
    seen = {k: v[:SCENES] for k, v in data["planner"].items()}
    variants = {"training scenes, the stored draw": seen,
                "training scenes, a fresh draw": fresh_draw(seen, cfg.world_config().velocity_noise),
                "test scenes": data["test"]}
    for name, split in variants.items():
        m, _ = evaluate(model, split, speed=False)
        print(f"{run.name}: {name}: L2 {m['l2_avg']:.3f}, col {m['col_avg']:.3f}", flush=True)
