"""The full model's batch-1 latency with its fusion (the merged inference path) and gate as an
earlier commit had them, against today's and the baseline, in one process, the order shuffled
on every repeat, medians:

    python results/reference/probes/fusion_gate_side_by_side.py REV [THREADS] [REPEATS]

The quick preset's models as benchmarks/model_speed.py builds them; the earlier code runs on
today's modules (its `_fuse_merged` and the gate's forward bound to them), so it must read the
same parameters. Prints both outputs' largest difference first (0: the same values to the bit).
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


fns = {"baseline": lambda: baseline(one), f"full, {rev}": full_with(then), "full, today": full_with(today)}
with torch.inference_mode():
    a, b = full_with(then)(), full_with(today)()
    print("largest difference of the plans:", float((a["trajectories"] - b["trajectories"]).abs().max()))
    seconds = {name: [] for name in fns}
    order, shuffle = list(fns), random.Random(0).shuffle
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        shuffle(order)
        for name in order:
            t0 = time.perf_counter()
            fns[name]()
            seconds[name].append(time.perf_counter() - t0)
median = {name: float(np.median(s)) for name, s in seconds.items()}
print(f"{threads} threads, {repeats} repeats: " + ", ".join(f"{n} {1e3 * t:.3f} ms" for n, t in median.items())
      + "; full / baseline: " + ", ".join(f"{n[6:]} {median[n] / median['baseline']:.4f}" for n in list(fns)[1:]))
