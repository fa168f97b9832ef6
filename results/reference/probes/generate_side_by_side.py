"""`dataset.generate` (two worker processes, the pool and the transfer of the scenes included)
against the same function at an earlier commit, in one process, the order shuffled, medians:

    python results/reference/probes/generate_side_by_side.py REV [SCENES] [REPEATS]   # default 10 000 scenes, 2 each

benchmarks/world_speed.py times today's alone; this times both in turn, so that both see the
machine alike (its speed moves by a third within minutes).
"""
import random
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from timing import module_at  # noqa: E402  (benchmarks/timing.py)
from uniuncer_mini.allocator import keep_freed_memory
from uniuncer_mini.world import dataset
from uniuncer_mini.world.config import WorldConfig

rev = sys.argv[1]
scenes, repeats = (int(sys.argv[2]) if len(sys.argv) > 2 else 10_000), (int(sys.argv[3]) if len(sys.argv) > 3 else 2)
keep_freed_memory()
generators = {rev: module_at(rev, "world.dataset").generate, "today": dataset.generate}
order = list(generators) * repeats
random.Random(0).shuffle(order)
seconds = {name: [] for name in generators}
for name in order:
    t0 = time.perf_counter()
    data = generators[name](WorldConfig(), scenes, 0, workers=2, progress=False)
    seconds[name].append(time.perf_counter() - t0)
    del data
    print(f"{name}: {seconds[name][-1]:.1f} s", flush=True)
median = {name: float(np.median(s)) for name, s in seconds.items()}
print(f"{scenes} scenes, medians: {rev} {median[rev]:.1f} s, today {median['today']:.1f} s, "
      f"ratio {median['today'] / median[rev]:.3f}")
