"""What `uniuncer_mini.allocator.keep_freed_memory` buys: page faults and time of a training step
(the quick preset's full model, batch 32, one thread) and of world generation (500 stage1 scenes,
one process), each in a fresh process with and without it, the two kinds of process alternating
(the setting is per process, so it cannot be interleaved within one); medians over the rounds.

    python results/reference/probes/keep_freed_memory.py [ROUNDS]   # default 3, about 2 min
"""
import json
import resource
import statistics
import subprocess
import sys
import time


def child(keep: bool) -> dict:
    import numpy as np
    import torch

    from uniuncer_mini.allocator import keep_freed_memory
    from uniuncer_mini.experiment.run import build_model, datasets
    from uniuncer_mini.experiment.runconfig import RunConfig
    from uniuncer_mini.models.interface import to_batch
    from uniuncer_mini.models.losses import losses
    from uniuncer_mini.world.config import WorldConfig
    from uniuncer_mini.world.dataset import generate

    if keep:
        assert keep_freed_memory(), "mallopt did not take the settings (not glibc?)"
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt

    f0, t0 = faults(), time.perf_counter()  # the world first, in a fresh process as a world worker is
    generate(WorldConfig(), 500, seed=7, workers=1, progress=False)
    world = {"world_s": time.perf_counter() - t0, "world_faults": faults() - f0}
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = RunConfig(preset="quick", s_uncer=True, d_uncer=True, uncer_gate=True)
    data = datasets(cfg, progress=False)
    model = build_model(cfg, data["train"]).train()
    batch = to_batch(data["train"], slice(0, cfg.resolved("batch_size")))
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step():
        terms = losses(model, model(batch), batch)
        optimiser.zero_grad()
        sum(terms.values()).backward()
        optimiser.step()
    for _ in range(3):
        step()
    seconds, f0 = [], faults()
    for _ in range(10):
        t0 = time.perf_counter()
        step()
        seconds.append(time.perf_counter() - t0)
    out = {"step_ms": 1e3 * float(np.median(seconds)), "step_faults": (faults() - f0) / 10}
    return world | out


def main():
    if len(sys.argv) > 1 and sys.argv[1] in ("keep", "default"):
        print(json.dumps(child(sys.argv[1] == "keep")))
        return
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    results = {"default": [], "keep": []}
    for _ in range(rounds):
        for kind in results:
            out = subprocess.run([sys.executable, __file__, kind], capture_output=True, text=True, check=True)
            results[kind].append(json.loads(out.stdout.strip().splitlines()[-1]))
    median = {kind: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for kind, runs in results.items()}
    print(json.dumps(median, indent=1))
    print(f"keep / default: training step {median['keep']['step_ms'] / median['default']['step_ms']:.3f}, "
          f"world {median['keep']['world_s'] / median['default']['world_s']:.3f}")


if __name__ == "__main__":
    main()
