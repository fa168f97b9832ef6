"""Benchmark of the world generator: scenes per second, memory and disk size of a dataset.

    python benchmarks/world_speed.py [--scenes 10000] [--workers 2] [--out results/benchmarks/world_speed.json]

Prints one JSON object and writes it to --out; the README quotes its figures. Goals: 10 000 scenes
in at most 30 s on 2 cores, a 10 000-scene dataset in at most 1 GB. `benchmarks/world_hashes.py`
checks that a faster generator still makes the same world.
"""
import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from uniuncer_mini.allocator import keep_freed_memory
from uniuncer_mini.evaluation.metrics import world_statistics
from uniuncer_mini.files import write_json
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate, save
from uniuncer_mini.world.observe import observe
from uniuncer_mini.world.scenario import build_scenes


def stage_times(cfg: WorldConfig, chunks: int = 6, size: int = 50) -> dict:
    """Milliseconds per scene, on one core, of building scenes (roads, traffic drafted and simulated
    in batches of `size`, as a worker does) and of observing them; medians over chunks."""
    build, obs = [], []
    for c in range(chunks):
        rngs = [np.random.default_rng([99, 0, c * size + i]) for i in range(size)]
        t0 = time.perf_counter()
        raws = build_scenes(cfg, rngs)
        t1 = time.perf_counter()
        for raw, rng in zip(raws, rngs):
            observe(raw, cfg, rng, False)
        t2 = time.perf_counter()
        build.append((t1 - t0) / size)
        obs.append((t2 - t1) / size)
    return {"build_scene_ms": round(1e3 * float(np.median(build)), 2), "observe_ms": round(1e3 * float(np.median(obs)), 2)}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks/world_speed.json"))
    args = parser.parse_args()
    keep_freed_memory()  # as a run and the world's command line do (uniuncer_mini/allocator.py)
    cfg = WorldConfig()
    t0 = time.perf_counter()
    data = generate(cfg, args.scenes, seed=0, workers=args.workers, progress=False)
    gen_s = time.perf_counter() - t0
    memory = sum(a.nbytes for a in data.values())
    sizes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for compress in (True, False):
            path = os.path.join(tmp, f"d{int(compress)}.npz")
            t1 = time.perf_counter()
            save(data, path, {"world": cfg.to_dict()}, compress=compress)
            sizes["compressed" if compress else "uncompressed"] = (os.path.getsize(path), time.perf_counter() - t1)
    report = {
        "scenes": args.scenes, "workers": args.workers, "cores": os.cpu_count(),
        "seconds": round(gen_s, 1), "scenes_per_s": round(args.scenes / gen_s, 1),
        "memory_mb": round(memory / 1e6, 1),
        "disk_compressed_mb": round(sizes["compressed"][0] / 1e6, 1), "save_compressed_s": round(sizes["compressed"][1], 1),
        "disk_uncompressed_mb": round(sizes["uncompressed"][0] / 1e6, 1),
        "one_core_median": stage_times(cfg),
        "world_statistics": world_statistics(data),
    }
    print(json.dumps(report, indent=1))
    write_json(args.out, report)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
