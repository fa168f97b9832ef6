"""The fusion's uncertainty encoder with the ReLU before the max over an element's vertices
(PointNet's order, the code before commit d16edf7) and after it (now; the same values and
gradients, tests/test_modules.py): training-step seconds measured in alternation, one thread,
batch 32, quick preset, medians and the median of the paired ratios. Two steps: the planner stage
of the sensor + true b instrument (the planner alone on cached inputs, 32 map slots of 20 vertices)
and the full model's joint step (perception and planner).

    python results/reference/probes/fusion_encoder_speed.py
"""
import time

import numpy as np
import torch
import torch.nn.functional as F

from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.experiment.train import _index, planner_input_cache
from uniuncer_mini.models import fusion
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.losses import losses

torch.set_num_threads(1)
torch.manual_seed(0)
NOW = fusion.UncertaintyFusion.encode


def before(self, mu, b):
    log_b = torch.log(b.clamp_min(1e-6))
    parts = [log_b] if self.fusion_input == "scale" else [mu / fusion.POSITION_UNIT, log_b]
    return self.element_layer(F.relu(self.vertex_layer(torch.cat(parts, dim=-1))).amax(dim=-2))


def paired(step, repeats=16):
    seconds = {"before": [], "now": []}
    for r in range(repeats):
        for name, encode in (("before", before), ("now", NOW)):
            fusion.UncertaintyFusion.encode = encode
            t0 = time.perf_counter()
            step()
            if r >= 2:  # warm-up
                seconds[name].append(time.perf_counter() - t0)
    ratio = np.median(np.array(seconds["now"]) / np.array(seconds["before"]))
    return {k: round(1e3 * float(np.median(v)), 1) for k, v in seconds.items()} | {"now / before": round(float(ratio), 3)}


def backward(model, terms):
    model.zero_grad()
    sum(terms.values()).backward()


cfg = RunConfig(preset="quick", perception="sensor", s_uncer=True, d_uncer=True)
data = datasets(cfg, progress=False)
instrument = build_model(cfg, data["train"]).train()
index = torch.arange(32)
inputs = _index(planner_input_cache(instrument, {k: v[:32] for k, v in data["train"].items()}), index)
target = {k: torch.as_tensor(np.asarray(data["train"][k][:32])) for k in ("ego_future", "command")}
print("planner stage, sensor + true b (ms):",
      paired(lambda: backward(instrument, instrument.planning_loss(instrument.planner(**inputs), target))))

cfg = RunConfig(preset="quick", s_uncer=True, d_uncer=True, uncer_gate=True, planner_reads="decoded", gate_target="ego")
full = build_model(cfg, data["train"]).train()
batch = to_batch(data["train"], slice(0, 32))
print("full model, joint step (ms):", paired(lambda: backward(full, losses(full, full(batch), batch))))
