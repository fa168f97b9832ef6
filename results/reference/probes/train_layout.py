"""One training step of the full model (quick preset, batch 32, one thread), three ways measured in
alternation: as it is, in channels-last memory layout, and with oneDNN (mkldnn) convolutions off:

    python results/reference/probes/train_layout.py
"""
import copy
import time

import numpy as np
import torch

from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.losses import losses

torch.set_num_threads(1)
torch.manual_seed(0)
cfg = RunConfig(preset="quick", s_uncer=True, d_uncer=True, uncer_gate=True)
data = datasets(cfg, progress=False)
batch = to_batch(data["train"], slice(0, 32))
plain = build_model(cfg, data["train"]).train()
channels_last = copy.deepcopy(plain).to(memory_format=torch.channels_last)
variants = {"as it is": (plain, batch, True),
            "channels-last": (channels_last, dict(batch, raster=batch["raster"].contiguous(memory_format=torch.channels_last)), True),
            "mkldnn off": (copy.deepcopy(plain), batch, False)}
optimisers = {name: torch.optim.AdamW(m.parameters(), lr=1e-4) for name, (m, _, _) in variants.items()}
seconds = {name: [] for name in variants}
for repeat in range(12):
    for name, (model, b, mkldnn) in variants.items():
        torch.backends.mkldnn.enabled = mkldnn
        t0 = time.perf_counter()
        terms = losses(model, model(b), b)
        optimisers[name].zero_grad()
        sum(terms.values()).backward()
        optimisers[name].step()
        if repeat >= 2:  # the first steps warm up
            seconds[name].append(time.perf_counter() - t0)
for name, values in seconds.items():
    print(f"{name}: {np.median(values):.3f} s per step")
