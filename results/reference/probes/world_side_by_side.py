"""The world generator against the same generator at an earlier commit, in one process, one core:
chunks of 50 scenes, each made by both in turn (the order alternating), per-chunk ratios:

    python results/reference/probes/world_side_by_side.py REV [CHUNKS] [SPLIT]

SPLIT: stage1 (default, the split benchmarks/world_speed.py makes) or stage2 (the hard split).

Both make the same scenes (benchmarks/world_hashes.py checks they are the same bits); the ratio is
that of `dataset.generate_scenes` (building, simulating and observing), the allocator set as in a run.
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from timing import module_at  # noqa: E402  (benchmarks/timing.py)
from uniuncer_mini.allocator import keep_freed_memory
from uniuncer_mini.world import dataset as today

keep_freed_memory()
before = module_at(sys.argv[1], "world.dataset")
chunks = int(sys.argv[2]) if len(sys.argv) > 2 else 16
split = sys.argv[3] if len(sys.argv) > 3 else "stage1"
seconds = {"before": [], "today": []}
for c in range(chunks):
    for name in (("before", "today") if c % 2 else ("today", "before")):
        module = before if name == "before" else today
        t0 = time.perf_counter()
        module.generate_scenes(module.WorldConfig(), 0, split, range(50 * c, 50 * c + 50))
        seconds[name].append((time.perf_counter() - t0) / 50)
b, t = np.array(seconds["before"]), np.array(seconds["today"])
print(f"{split}, ms per scene: {sys.argv[1]} {1e3 * np.median(b):.2f}, today {1e3 * np.median(t):.2f}; "
      f"median of the per-chunk ratios today / {sys.argv[1]}: {np.median(t / b):.3f}")
