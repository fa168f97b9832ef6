"""Resident memory of the planner stage's input cache: a process's size after loading the datasets
of an instrument row with 20 000 planner scenes (probe_velocity's world), after one cache of
2 000 of them, and after a second. Before batch_keys (commit 29a4c31) the first cache cost
+0.5 GB of heap fragmentation; set MALLOC_MMAP_THRESHOLD_=1000000 to see the allocator's part.

    python results/reference/probes/cache_memory.py
"""
import torch

from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.experiment.train import planner_input_cache


def resident_gb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 1e9


torch.set_num_threads(1)
cfg = RunConfig(preset="paper", perception="sensor", token_scale=True, fresh_noise=True, planner_scenes=20000,
                world={"noise_mult": 2.0, "element_noise_spread": 0.7, "velocity_noise": 2.0})
data = datasets(cfg, progress=False)
model = build_model(cfg, data["train"])
scenes = {k: v[:2000] for k, v in data["planner"].items()}
print(f"datasets loaded: {resident_gb():.2f} GB")
first = planner_input_cache(model, scenes)
print(f"after one cache of 2 000 scenes: {resident_gb():.2f} GB")
second = planner_input_cache(model, scenes)
print(f"after a second: {resident_gb():.2f} GB")
