"""Both fusion branches in one call (`UncertaintyFusion.fuse` without gradients) against one call
per branch (`forward`, what training runs), measured side by side in one process, one thread,
interleaved, medians:

    python results/reference/probes/fusion_branches_merged.py

1. the fusion alone at batch 1 (24 map elements of 20 vertices, 20 agents of 5, as in the model):
   aten calls and microseconds;
2. the whole full model's batch-1 latency against the baseline's, with each path (the quick
   preset's model, as benchmarks/model_speed.py builds it);
Training keeps the per-branch path: this probe's first version (commit 5ee7b1b) timed the merged
layout at batch 32 with gradients, forward + backward, at 1.22 times the per-branch one (1.17 with
the branches' rows laid out branch-major, as `_fuse_merged` does, measured 2026-12-22).
"""
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from timing import interleaved  # noqa: E402  (benchmarks/timing.py)
from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.fusion import UncertaintyFusion
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
torch.manual_seed(0)


def inputs(batch: int) -> dict:
    g = torch.Generator().manual_seed(1)
    return {"map": (torch.randn(batch, 24, 64, generator=g), torch.randn(batch, 24, 20, 2, generator=g) * 10,
                    torch.rand(batch, 24, 20, 2, generator=g) + 0.1, torch.rand(batch, 24, generator=g) > 0.3),
            "agent": (torch.randn(batch, 20, 64, generator=g), torch.randn(batch, 20, 5, 2, generator=g) * 10,
                      torch.rand(batch, 20, 5, 2, generator=g) + 0.1, torch.rand(batch, 20, generator=g) > 0.3)}


def aten_calls(fn) -> int:
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return sum(e.count for e in prof.key_averages() if e.key.startswith("aten::"))


fusion = UncertaintyFusion(64, ("map", "agent"), 4)
one = inputs(1)
paths = {"per branch": lambda x: {n: fusion(n, *a) for n, a in x.items()}, "merged": fusion._fuse_merged}
with torch.inference_mode():
    fusion.fuse(one)  # the stacked weights, cached from here on
    calls = {name: aten_calls(lambda: fn(one)) for name, fn in paths.items()}
    alone = interleaved({name: (lambda fn=fn: fn(one)) for name, fn in paths.items()}, 3000)
print("fusion alone, batch 1: " + ", ".join(f"{n} {calls[n]} calls {1e6 * alone[n]:.0f} us" for n in paths)
      + f" (ratio {alone['merged'] / alone['per branch']:.3f})")

cfgs = {"baseline": RunConfig(preset="quick"), "full": RunConfig(preset="quick", s_uncer=True, d_uncer=True, uncer_gate=True)}
data = datasets(cfgs["baseline"], progress=False)
models = {name: build_model(cfg, data["train"]).eval() for name, cfg in cfgs.items()}
x1 = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
full_fusion = models["full"].planner.fusion
merged_fuse = full_fusion.fuse


def per_branch_fuse(branches):
    return {n: full_fusion(n, *a) for n, a in branches.items()}


def full_with(fuse):
    def run():
        full_fusion.fuse = fuse
        models["full"](x1)
    return run


with torch.inference_mode():
    latency = interleaved({"baseline": lambda: models["baseline"](x1), "full, merged": full_with(merged_fuse),
                     "full, per branch": full_with(per_branch_fuse)}, 400)
full_fusion.fuse = merged_fuse
print("model latency, batch 1: " + ", ".join(f"{n} {1e3 * t:.2f} ms" for n, t in latency.items())
      + f"; full / baseline: merged {latency['full, merged'] / latency['baseline']:.4f},"
      f" per branch {latency['full, per branch'] / latency['baseline']:.4f}")
