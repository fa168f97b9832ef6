"""Cost of the UniUncer modules, measured side by side in one process on this machine.

    python benchmarks/model_speed.py [--threads 2] [--budgets]

1. overhead of the full model vs the baseline: parameter ratio and batch-1 inference latency ratio
   (interleaved repeats, medians; the paper pays +6.5 % parameters and -7.6 % FPS);
2. training throughput (samples/s at the preset's batch size) and achieved GFLOP/s (torch's FLOP
   counter over one forward + backward) as a share of this machine's fp32 matrix-multiply peak,
   timed interleaved with the training steps (medians), so that both see the machine alike;
3. with --budgets: wall time of one quick and one paper run of the full model (warm world cache,
   so the figure is training + evaluation; the first-ever run also generates the world).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from timing import interleaved  # benchmarks/timing.py
from uniuncer_mini.allocator import keep_freed_memory
from uniuncer_mini.experiment.run import build_model, datasets, run_experiment
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.experiment.train import adamw
from uniuncer_mini.files import write_json
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.losses import losses

FULL = dict(s_uncer=True, d_uncer=True, uncer_gate=True)
PEAK_N, PEAK_PRODUCTS = 1024, 5   # the peak: fp32 n x n matrix products, this many per timed call


def quick_model(threads: int, **fields):
    """(the quick preset's model with RunConfig fields set, a training batch of the preset's size),
    as a run trains it: the allocator setting, `threads` torch threads, seed 0 (the timing probes)."""
    keep_freed_memory()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = RunConfig(preset="quick", **fields)
    data = datasets(cfg, progress=False)
    return build_model(cfg, data["train"]), to_batch(data["train"], slice(0, cfg.resolved("batch_size")))


def train_step(model, batch: dict):
    """(one training step as a function: forward, losses, backward, AdamW update as training makes it; its FLOPs)."""
    model.train()
    optimiser = adamw(model.parameters(), lr=1e-4)  # as training builds it

    def step():
        terms = losses(model, model(batch), batch)
        optimiser.zero_grad()
        sum(terms.values()).backward()
        optimiser.step()
    with FlopCounterMode(display=False) as counter:
        step()
    return step, float(counter.get_total_flops())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200, help="latency repeats per model")
    parser.add_argument("--budgets", action="store_true", help="also time one quick and one paper run")
    parser.add_argument("--out", default="results/benchmarks/model_speed.json")
    args = parser.parse_args()
    keep_freed_memory()  # as a run and the world's command line do (uniuncer_mini/allocator.py)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfgs = {"baseline": RunConfig(preset="quick"), "full": RunConfig(preset="quick", **FULL)}
    data = datasets(cfgs["baseline"], progress=False)
    models = {name: build_model(cfg, data["train"]) for name, cfg in cfgs.items()}
    report = {"threads": args.threads}
    params = {name: sum(p.numel() for p in m.parameters()) for name, m in models.items()}
    report["params"] = params
    report["param_ratio"] = params["full"] / params["baseline"]

    one = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
    with torch.inference_mode():
        for m in models.values():
            m.eval()
        lat = interleaved({name: (lambda m=m: m(one)) for name, m in models.items()}, args.repeats)
    report["latency_ms"] = {k: 1e3 * v for k, v in lat.items()}
    report["fps"] = {k: 1 / v for k, v in lat.items()}
    report["latency_ratio"] = lat["full"] / lat["baseline"]

    bs = cfgs["baseline"].resolved("batch_size")
    batch = to_batch(data["train"], slice(0, bs))
    steps = {name: train_step(m, batch) for name, m in models.items()}
    a, b = torch.randn(PEAK_N, PEAK_N), torch.randn(PEAK_N, PEAK_N)
    # the peak measured between the training steps: this machine's speed changes within seconds, and a
    # share is only a share of the speed the machine had while the steps ran
    seconds = interleaved({**{name: step for name, (step, _) in steps.items()},
                           "matmul": lambda: [a @ b for _ in range(PEAK_PRODUCTS)]}, repeats=20)
    peak = PEAK_PRODUCTS * 2 * PEAK_N ** 3 / seconds["matmul"] / 1e9
    report["matmul_peak_gflops"] = peak
    for name, (_, flops) in steps.items():
        report[f"train_{name}"] = {"samples_per_s": bs / seconds[name], "gflop_per_step": flops / 1e9,
                                   "gflops": flops / seconds[name] / 1e9,
                                   "share_of_peak": flops / seconds[name] / 1e9 / peak}
    if args.budgets:
        for preset in ("quick", "paper"):
            cfg = RunConfig(preset=preset, threads=args.threads, **FULL)
            datasets(cfg, progress=False)  # warm the cache: the budget is the run itself
            t0 = time.perf_counter()
            run_experiment(cfg, progress=False)
            report[f"{preset}_run_s"] = time.perf_counter() - t0
    print(json.dumps(report, indent=2))
    write_json(Path(args.out), report)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
