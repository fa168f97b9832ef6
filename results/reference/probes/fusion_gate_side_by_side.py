"""The full model's batch-1 latency with its fusion (the merged inference path) and gate as an
earlier commit had them, against today's and the baseline, in one process, the order shuffled
on every repeat, medians:

    python results/reference/probes/fusion_gate_side_by_side.py REV [THREADS] [REPEATS]

The quick preset's models as benchmarks/model_speed.py builds them; the earlier code runs on
today's modules (its `_fuse_merged` and the gate's forward bound to them), so it must read the
same parameters. Prints the merged fusion alone (inputs of the model's sizes) timed both ways,
then the largest difference of the two plans (0: the same values to the bit), then the latencies.
"""
import random
import sys
import time
import types
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from model_speed import quick_model  # noqa: E402  (benchmarks/model_speed.py)
from timing import module_at  # noqa: E402
from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch

rev = sys.argv[1]
threads, repeats = (int(sys.argv[2]) if len(sys.argv) > 2 else 2), (int(sys.argv[3]) if len(sys.argv) > 3 else 1000)
full, _ = quick_model(threads, s_uncer=True, d_uncer=True, uncer_gate=True)
cfg = RunConfig(preset="quick")
data = datasets(cfg, progress=False)
baseline = build_model(cfg, data["train"]).eval()
full.eval()
one = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
fusion, gate = full.planner.fusion, full.planner.gate
then = (types.MethodType(module_at(rev, "models.fusion").UncertaintyFusion._fuse_merged, fusion),
        types.MethodType(module_at(rev, "models.gate").UncertaintyGate.forward, gate))
today = (fusion._fuse_merged, gate.forward)


def full_with(parts):
    def run():
        fusion._fuse_merged, gate.forward = parts
        return full(one)
    return run




def shuffled_medians(fns: dict, repeats: int) -> dict:
    """{name: median seconds}, the functions called in a new random order on every repeat (a
    fixed order favours whichever runs right after another on warm caches)."""
    seconds, order, shuffle = {name: [] for name in fns}, list(fns), random.Random(0).shuffle
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        shuffle(order)
        for name in order:
            t0 = time.perf_counter()
            fns[name]()
            seconds[name].append(time.perf_counter() - t0)
    return {name: float(np.median(s)) for name, s in seconds.items()}


# the fusion alone at batch 1, on inputs of the model's sizes (24 map elements of 20 vertices, 20 agents of 5)
g = torch.Generator().manual_seed(1)
branches = {"map": (torch.randn(1, 24, 64, generator=g), torch.randn(1, 24, 20, 2, generator=g) * 10,
                    torch.rand(1, 24, 20, 2, generator=g) + 0.1, torch.rand(1, 24, generator=g) > 0.3),
            "agent": (torch.randn(1, 20, 64, generator=g), torch.randn(1, 20, 5, 2, generator=g) * 10,
                      torch.rand(1, 20, 5, 2, generator=g) + 0.1, torch.rand(1, 20, generator=g) > 0.3)}
with torch.inference_mode():
    alone = shuffled_medians({rev: lambda: then[0](branches), "today": lambda: today[0](branches)}, 20 * repeats)
print(f"the merged fusion alone: {rev} {1e6 * alone[rev]:.1f} us, today {1e6 * alone['today']:.1f} us")

fns = {"baseline": lambda: baseline(one), f"full, {rev}": full_with(then), "full, today": full_with(today)}
with torch.inference_mode():
    a, b = full_with(then)(), full_with(today)()
    print("largest difference of the plans:", float((a["trajectories"] - b["trajectories"]).abs().max()))
    median = shuffled_medians(fns, repeats)
print(f"{threads} threads, {repeats} repeats: " + ", ".join(f"{n} {1e3 * t:.3f} ms" for n, t in median.items())
      + "; full / baseline: " + ", ".join(f"{n[6:]} {median[n] / median['baseline']:.4f}" for n in list(fns)[1:]))
