"""Cost of the UniUncer modules, measured side by side in one process on this machine.

    python benchmarks/model_speed.py [--threads 2] [--budgets]

1. overhead of the full model vs the baseline: parameter ratio and batch-1 inference latency ratio
   (interleaved repeats, medians; the paper pays +6.5 % parameters and -7.6 % FPS);
2. training throughput (samples/s at the preset's batch size) and achieved GFLOP/s (torch's FLOP
   counter over one forward + backward) as a share of this machine's fp32 matrix-multiply peak;
3. with --budgets: wall time of one quick and one paper run of the full model (warm world cache,
   so the figure is training + evaluation; the first-ever run also generates the world).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from uniuncer_mini.experiment.run import build_model, datasets, run_experiment
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.files import write_json
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.losses import losses

FULL = dict(s_uncer=True, d_uncer=True, uncer_gate=True)


def matmul_peak(threads: int, n: int = 1024, repeats: int = 20) -> float:
    """Median fp32 GFLOP/s of an n x n matrix product."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * n ** 3 / float(np.median(times)) / 1e9


def latencies(models: dict, batch: dict, repeats: int) -> dict:
    """Median seconds of a batch-1 forward pass, the models measured in alternation."""
    times = {name: [] for name in models}
    with torch.inference_mode():
        for m in models.values():
            m.eval()
            m(batch)
        for _ in range(repeats):
            for name, m in models.items():
                t0 = time.perf_counter()
                m(batch)
                times[name].append(time.perf_counter() - t0)
    return {name: float(np.median(t)) for name, t in times.items()}


def train_step_cost(model, batch: dict, repeats: int) -> tuple[float, float]:
    """(median seconds, FLOPs) of one training step: forward, losses, backward, AdamW update."""
    model.train()
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        terms = losses(model, model(batch), batch)
        optimiser.zero_grad()
        sum(terms.values()).backward()
        optimiser.step()
    with FlopCounterMode(display=False) as counter:
        step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(counter.get_total_flops())


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200, help="latency repeats per model")
    parser.add_argument("--budgets", action="store_true", help="also time one quick and one paper run")
    parser.add_argument("--out", default="results/benchmarks/model_speed.json")
    args = parser.parse_args()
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
    lat = latencies(models, one, args.repeats)
    report["latency_ms"] = {k: 1e3 * v for k, v in lat.items()}
    report["fps"] = {k: 1 / v for k, v in lat.items()}
    report["latency_ratio"] = lat["full"] / lat["baseline"]

    bs = cfgs["baseline"].resolved("batch_size")
    batch = to_batch(data["train"], slice(0, bs))
    peak = matmul_peak(args.threads)
    report["matmul_peak_gflops"] = peak
    for name, m in models.items():
        seconds, flops = train_step_cost(m, batch, repeats=20)
        report[f"train_{name}"] = {"samples_per_s": bs / seconds, "gflop_per_step": flops / 1e9,
                                   "gflops": flops / seconds / 1e9, "share_of_peak": flops / seconds / 1e9 / peak}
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
