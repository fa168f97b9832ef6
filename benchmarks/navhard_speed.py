"""Benchmark of the two-stage benchmark's evaluation: preparing the groups (the planner-independent
stage-2 candidates), scoring a planner on them, and the time of a navhard run of a sweep.

    python benchmarks/navhard_speed.py [--groups 40] [--sweep results/reference/navhard_ablation]
                                       [--out results/benchmarks/navhard_speed.json]

Prints one JSON object and writes it to --out. Goals (issue 10): scoring 1 000 groups (all their
candidates) in at most 60 s; one navhard run of the paper-like preset in at most 6 minutes. The
scoring is the constant-velocity planner's (no network), so it measures the benchmark alone; per
group medians over chunks of 10 groups, extrapolated to 1 000 groups.
"""
import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from uniuncer_mini.evaluation import navhard, two_stage
from uniuncer_mini.files import write_json
from uniuncer_mini.world.config import WorldConfig

CHUNK = 10


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--groups", type=int, default=40)
    parser.add_argument("--sweep", type=Path, default=Path("results/reference/navhard_ablation"),
                        help="a navhard sweep whose runs' total_s to report (skipped when absent)")
    parser.add_argument("--out", type=Path, default=Path("results/benchmarks/navhard_speed.json"))
    args = parser.parse_args()
    cfg = WorldConfig()
    groups = navhard.build_groups(cfg, 11, range(args.groups))
    prepare, score, prepared = [], [], []
    planner = two_stage.reference_planners()["constant velocity"]
    for start in range(0, args.groups, CHUNK):
        chunk = groups[start:start + CHUNK]
        t0 = time.perf_counter()
        ready = two_stage.prepare(chunk, progress=False, workers=1)
        t1 = time.perf_counter()
        two_stage.evaluate(planner, chunk, cfg, 11, progress=False, prepared=ready)
        t2 = time.perf_counter()
        prepare.append((t1 - t0) / len(chunk))
        score.append((t2 - t1) / len(chunk))
        prepared += ready
    scenes = 2 * (1 + len(two_stage.CANDIDATE_SPEEDS) * len(two_stage.CANDIDATE_OFFSETS))
    result = {"groups": args.groups, "scenes_per_group": scenes, "cores": 1,
              "prepare_s_per_group": round(statistics.median(prepare), 3),
              "score_s_per_group": round(statistics.median(score), 3),
              "score_1000_groups_s": round(1000 * statistics.median(score), 1),
              "score_ms_per_scene": round(1e3 * statistics.median(score) / scenes, 1)}
    runs = sorted(args.sweep.glob("runs/*/metrics.json")) if args.sweep.exists() else []
    if runs:
        total = [json.loads(p.read_text())["total_s"] for p in runs]
        result.update({"sweep": str(args.sweep), "run_minutes_median": round(float(np.median(total)) / 60, 2),
                       "run_minutes_max": round(max(total) / 60, 2), "runs": len(total)})
    print(json.dumps(result, indent=1))
    write_json(args.out, result)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
