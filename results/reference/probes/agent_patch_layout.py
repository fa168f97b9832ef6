"""An AgentPatch's forward + backward (batch 32, 20 agents) with its convolutions channels-last,
as MiniSparseDrive keeps them, against the same module NCHW: grid_sample returns NCHW patches,
so the channels-last module pays a layout copy forward and backward. Interleaved medians, one
thread, then each way's top ops:

    python results/reference/probes/agent_patch_layout.py
"""
import copy
import sys
from pathlib import Path

import torch
from torch.profiler import profile

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from timing import interleaved  # noqa: E402  benchmarks/timing.py
from uniuncer_mini.models.evidence import AgentPatch  # noqa: E402

torch.set_num_threads(1)
torch.manual_seed(0)
raster = torch.rand(32, 20, 64, 64).contiguous(memory_format=torch.channels_last)
centre = torch.rand(32, 20, 2) * 30
modules = {"channels_last": AgentPatch(128).to(memory_format=torch.channels_last)}
modules["nchw"] = copy.deepcopy(modules["channels_last"]).to(memory_format=torch.contiguous_format)


def step(module):
    def run():
        module.zero_grad(set_to_none=True)
        module(raster, centre).sum().backward()
    return run


print({name: f"{1e3 * s:.1f} ms" for name, s in interleaved({n: step(m) for n, m in modules.items()}, 30).items()})
for name, module in modules.items():
    with profile() as prof:
        for _ in range(5):
            step(module)()
    print(name)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=8))
