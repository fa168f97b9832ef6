"""The Hungarian costs of a whole batch in one call (`matching.match` since stop 38) against the
same function called sample by sample (as the loop before it computed them), side by side in one
process, interleaved, medians: the two matchings of a batch alone, and a training step of the
quick preset's full model at batch 32 (forward, losses, backward, AdamW). The matchings are the
same either way (tests/test_modules.py).

    python results/reference/probes/batched_matching.py [THREADS]   # default 1, as a sweep worker
"""
import copy
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from model_speed import FULL, quick_model, train_step  # noqa: E402  (benchmarks/)
from timing import interleaved  # noqa: E402
from uniuncer_mini.models import model as model_module
from uniuncer_mini.models.matching import match


def per_sample(logits, vertices, gt_class, gt_vertices, symmetric):
    return [m for i in range(len(logits))
            for m in match(logits[i:i + 1], vertices[i:i + 1], gt_class[i:i + 1], gt_vertices[i:i + 1], symmetric)]


def main():
    batched, batch = quick_model(int(sys.argv[1]) if len(sys.argv) > 1 else 1, **FULL)
    looped = copy.deepcopy(batched)
    with torch.no_grad():
        out = batched._perceive(batch["raster"])
    args = [(out["map_logits"], out["map_mu"], batch["map_class"], batch["map_points"], True),
            (out["agent_logits"], out["agent_vertices"], batch["agent_class"], batch["agent_vertices"], False)]
    alone = interleaved({"batched": lambda: [match(*a) for a in args], "per sample": lambda: [per_sample(*a) for a in args]}, 30)
    step_batched, step_looped = train_step(batched, batch)[0], train_step(looped, batch)[0]

    def with_per_sample(step):
        def run():
            model_module.match = per_sample   # what MiniSparseDrive._match calls
            try:
                step()
            finally:
                model_module.match = match
        return run
    steps = interleaved({"batched": step_batched, "per sample": with_per_sample(step_looped)}, 15)
    print(f"both matchings of a batch: per sample {1e3 * alone['per sample']:.1f} ms, batched {1e3 * alone['batched']:.1f} ms")
    print(f"training step: per sample {1e3 * steps['per sample']:.1f} ms, batched {1e3 * steps['batched']:.1f} ms "
          f"(ratio {steps['batched'] / steps['per sample']:.3f})")


if __name__ == "__main__":
    main()
