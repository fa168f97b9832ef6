"""Batch-1 latency of the quick baseline and full model, eager and torch.compile'd, interleaved,
medians, one thread:

    python results/reference/probes/compile_try.py
"""
import time, numpy as np, torch
from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
torch.set_num_threads(1)
torch.manual_seed(0)
cfgs = {"baseline": RunConfig(preset="quick"), "full": RunConfig(preset="quick", s_uncer=True, d_uncer=True, uncer_gate=True)}
data = datasets(cfgs["baseline"], progress=False)
models = {n: build_model(c, data["train"]).eval() for n, c in cfgs.items()}
one = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
compiled = {}
for n, m in models.items():
    t0 = time.perf_counter()
    c = torch.compile(m)
    with torch.inference_mode():
        c(one); c(one)
    compiled[n] = c
    print(n, "compile s", round(time.perf_counter() - t0, 1), flush=True)
    with torch.inference_mode():
        a, b = m(one)["trajectories"], c(one)["trajectories"]
    print("  max diff", (a - b).abs().max().item())
times = {k: [] for k in ["baseline", "full", "baseline_c", "full_c"]}
with torch.inference_mode():
    for _ in range(100):
        for n in models:
            for tag, mm in ((n, models[n]), (n + "_c", compiled[n])):
                t0 = time.perf_counter(); mm(one); times[tag].append(time.perf_counter() - t0)
med = {k: 1e3 * np.median(v) for k, v in times.items()}
print(med, "ratio eager", med["full"] / med["baseline"], "ratio compiled", med["full_c"] / med["baseline_c"])
