"""The merged fusion (`UncertaintyFusion.fuse`) timed where it runs, inside the full model's
batch-1 forward, and alone on the very inputs it had there, one after the other, medians:

    python results/reference/probes/fusion_in_model.py [THREADS] [REPEATS]

Inside the model each of its ops follows the convolutions and attention of the perception,
which leave the caches cold for it; alone, the same calls run back to back on warm caches.
"""
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from model_speed import FULL, quick_model  # noqa: E402  (benchmarks/model_speed.py)
from uniuncer_mini.experiment.run import datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch

threads, repeats = (int(sys.argv[1]) if len(sys.argv) > 1 else 1), (int(sys.argv[2]) if len(sys.argv) > 2 else 300)
model, _ = quick_model(threads, **FULL)
model.eval()
data = datasets(RunConfig(preset="quick"), progress=False)
one = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
fusion, fuse = model.planner.fusion, model.planner.fusion.fuse
inside, seen = [], {}


def timed(inputs):
    seen["inputs"] = inputs
    t0 = time.perf_counter()
    out = fuse(inputs)
    inside.append(time.perf_counter() - t0)
    return out


fusion.fuse = timed
with torch.inference_mode():
    for _ in range(20):
        model(one)
    inside.clear()
    model_seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model(one)
        model_seconds.append(time.perf_counter() - t0)
    alone = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fuse(seen["inputs"])
        alone.append(time.perf_counter() - t0)
print(f"{threads} thread(s): the full model {1e3 * np.median(model_seconds):.2f} ms; the fusion inside it "
      f"{1e6 * np.median(inside):.0f} us, alone {1e6 * np.median(alone):.0f} us (ratio {np.median(inside) / np.median(alone):.2f})")
