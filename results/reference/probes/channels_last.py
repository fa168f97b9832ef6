"""Convolutions channels-last (what MiniSparseDrive does) against the default NCHW layout, side by
side in one process, one thread (as a sweep worker), interleaved, medians:

    python results/reference/probes/channels_last.py [baseline|full] [threads]

1. a training step at batch 32 (forward, losses, backward, AdamW), the quick preset's model;
2. the batch-1 inference latency.
The NCHW copy is the same model with its 4-D weights made contiguous again, so its BEV encoders
take the raster as it comes (the model as it was before commit "channels-last convolutions").
"""
import copy
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from timing import interleaved  # noqa: E402  (benchmarks/timing.py)
from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.losses import losses

FULL = dict(s_uncer=True, d_uncer=True, uncer_gate=True)


def nchw(model):
    """A copy of model with NCHW weights; its BEV encoders feed the raster in their weights' layout."""
    return copy.deepcopy(model).to(memory_format=torch.contiguous_format)


def main():
    torch.set_num_threads(int(sys.argv[2]) if len(sys.argv) > 2 else 1)
    torch.manual_seed(0)
    cfg = RunConfig(preset="quick", **(FULL if sys.argv[1:2] == ["full"] else {}))
    data = datasets(cfg, progress=False)
    models = {"channels_last": build_model(cfg, data["train"])}
    models["nchw"] = nchw(models["channels_last"])
    batch = to_batch(data["train"], slice(0, cfg.resolved("batch_size")))

    def step(model):
        optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)

        def run():
            optimiser.zero_grad()
            sum(losses(model, model(batch), batch).values()).backward()
            optimiser.step()
        return run
    for m in models.values():
        m.train()
    train = interleaved({name: step(m) for name, m in models.items()}, 10)
    one = {k: v for k, v in to_batch(data["test"], slice(0, 1)).items() if k in ("raster", "ego_status")}
    for m in models.values():
        m.eval()
    with torch.inference_mode():
        latency = interleaved({name: (lambda m=m: m(one)) for name, m in models.items()}, 150)
    print(f"training step, batch {len(batch['raster'])}: NCHW {train['nchw']:.3f} s, channels-last "
          f"{train['channels_last']:.3f} s (ratio {train['channels_last'] / train['nchw']:.3f})")
    print(f"batch-1 latency: NCHW {1e3 * latency['nchw']:.2f} ms, channels-last {1e3 * latency['channels_last']:.2f} ms "
          f"(ratio {latency['channels_last'] / latency['nchw']:.3f})")


if __name__ == "__main__":
    main()
