"""What b costs a planner training step: the instrument planner on the sensor's vertices (three
planners, as grid `main`'s rows), without and with the world's true b through the fusion module;
median seconds of one planner-stage step (forward, loss, backward, AdamW) on 32 scenes, one
thread, and the step's busiest operators with b:

    python results/reference/probes/b_planner_step.py
"""
import time

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.experiment.train import planner_input_cache
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
cfgs = {"sensor": RunConfig(preset="quick", perception="sensor", planner_ensemble=3),
        "sensor + b": RunConfig(preset="quick", perception="sensor", s_uncer=True, d_uncer=True, planner_ensemble=3)}
data = datasets(cfgs["sensor"], progress=False)
scenes = {k: v[:32] for k, v in data["train"].items()}
seconds = {}
for name, cfg in cfgs.items():
    torch.manual_seed(0)
    model = build_model(cfg, data["train"])
    cache = planner_input_cache(model, scenes)
    batch = {k: v for k, v in to_batch(data["train"], slice(0, 32)).items() if k in model.planning_keys}
    model.train()
    optimiser = torch.optim.AdamW(model.planner.parameters(), lr=1e-4)

    def step():
        terms = model.planning_loss(model.planner(**model.training_inputs(cache, batch)), batch)
        optimiser.zero_grad()
        sum(terms.values()).backward()
        optimiser.step()
    for _ in range(3):
        step()
    times = []
    for _ in range(30):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    seconds[name] = float(np.median(times))
    print(f"{name}: {1e3 * seconds[name]:.1f} ms per step")
print(f"ratio {seconds['sensor + b'] / seconds['sensor']:.2f}")
with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
    for _ in range(5):
        step()
print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=12, max_name_column_width=40,
                                                         max_shapes_column_width=60))
