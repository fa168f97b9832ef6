"""What the full model's fusion module and gate cost at batch 1: the median time of their forward
calls against the whole model's, one thread, smoke-preset model (the same network as any preset):

    python results/reference/probes/fusion_share.py
"""
import time

import numpy as np
import torch

from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
cfg = RunConfig(preset="smoke", s_uncer=True, d_uncer=True, uncer_gate=True)
data = datasets(cfg, progress=False)
one = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
torch.manual_seed(0)
model = build_model(cfg, data["train"]).eval()
seconds: dict[str, list] = {}


def timed(module, name):
    forward = module.forward

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = forward(*args, **kwargs)
        seconds.setdefault(name, []).append(time.perf_counter() - t0)
        return out
    module.forward = wrapper


for module, name in ((model.planner.fusion, "fusion"), (model.planner.gate, "gate"), (model.planner, "planner"), (model, "model")):
    timed(module, name)
with torch.inference_mode():
    for _ in range(400):
        model(one)
for name, values in seconds.items():
    calls = 2 if name == "fusion" else 1  # the fusion runs once per branch
    print(f"{name}: {1e3 * calls * np.median(values):.3f} ms per model call")
