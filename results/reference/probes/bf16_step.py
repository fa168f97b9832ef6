"""A training step of the quick full model under bf16 autocast against fp32, in one process, the
order shuffled on every repeat, medians; and the largest 3 x 3 convolution (96 channels, 16 x 16,
batch 32, forward + backward) alone both ways:

    python results/reference/probes/bf16_step.py [THREADS] [REPEATS]

Autocast pays off only where the CPU has bf16 instructions (AVX-512 BF16 or AMX); `lscpu` tells.
"""
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from model_speed import FULL, quick_model, train_step  # noqa: E402  (benchmarks/model_speed.py)


def shuffled_medians(fns: dict, repeats: int) -> dict:
    seconds, order = {name: [] for name in fns}, list(fns)
    for fn in fns.values():
        fn()
        fn()
    for _ in range(repeats):
        random.shuffle(order)
        for name in order:
            t0 = time.perf_counter()
            fns[name]()
            seconds[name].append(time.perf_counter() - t0)
    return {name: float(np.median(s)) for name, s in seconds.items()}


def autocast(fn):
    def run():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return fn()
    return run


threads, repeats = (int(sys.argv[1]) if len(sys.argv) > 1 else 1), (int(sys.argv[2]) if len(sys.argv) > 2 else 15)
model, batch = quick_model(threads, **FULL)
step, _ = train_step(model, batch)
steps = shuffled_medians({"fp32": step, "bf16": autocast(step)}, repeats)
x = torch.randn(32, 96, 16, 16).contiguous(memory_format=torch.channels_last).requires_grad_()
conv = torch.nn.Conv2d(96, 96, 3, padding=1).to(memory_format=torch.channels_last)
convs = shuffled_medians({"fp32": lambda: conv(x).sum().backward(),
                          "bf16": lambda: autocast(lambda: conv(x))().float().sum().backward()}, 4 * repeats)
print(f"training step: fp32 {1e3 * steps['fp32']:.1f} ms, bf16 autocast {1e3 * steps['bf16']:.1f} ms, "
      f"ratio {steps['bf16'] / steps['fp32']:.3f}")
print(f"the 96-channel convolution alone: fp32 {1e3 * convs['fp32']:.2f} ms, bf16 {1e3 * convs['bf16']:.2f} ms, "
      f"ratio {convs['bf16'] / convs['fp32']:.3f}")
