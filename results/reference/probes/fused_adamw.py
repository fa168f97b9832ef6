"""AdamW's per-tensor loop (torch's default on a CPU) against its foreach variant (`train.adamw`
since stop 38) and its fused one, side by side in one process, interleaved,
medians: the optimiser step alone and a whole training step of the quick preset's full model at
batch 32, each variant on its own copy of the model; then how far the copies' parameters drifted
apart (the loop and foreach agree to the bit; fused rounds differently, and training amplifies it).

    python results/reference/probes/fused_adamw.py [THREADS]   # default 1, as a sweep worker
"""
import copy
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from model_speed import FULL, quick_model  # noqa: E402  (benchmarks/)
from timing import interleaved  # noqa: E402
from uniuncer_mini.models.losses import losses

VARIANTS = {"loop": {"foreach": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}


def main():
    model, batch = quick_model(int(sys.argv[1]) if len(sys.argv) > 1 else 1, **FULL)
    copies, steps, updates = {}, {}, {}
    for name, kwargs in VARIANTS.items():
        m = copies[name] = copy.deepcopy(model).train()
        optimiser = torch.optim.AdamW(m.parameters(), lr=1e-3, weight_decay=1e-2, **kwargs)

        def step(m=m, optimiser=optimiser):
            terms = losses(m, m(batch), batch)
            optimiser.zero_grad()
            sum(terms.values()).backward()
            optimiser.step()
        steps[name], updates[name] = step, optimiser.step
    whole = interleaved(steps, 12)
    alone = interleaved(updates, 50)  # on the gradients the last training step left
    for name in VARIANTS:
        print(f"{name}: training step {1e3 * whole[name]:.1f} ms ({whole[name] / whole['loop']:.3f} of the loop's), "
              f"optimiser step alone {1e3 * alone[name]:.2f} ms")
    flat = {name: torch.cat([p.detach().flatten() for p in m.parameters()]) for name, m in copies.items()}
    print("largest parameter difference from the loop's copy after the same steps:",
          {name: float((flat[name] - flat["loop"]).abs().max()) for name in VARIANTS})


if __name__ == "__main__":
    main()
