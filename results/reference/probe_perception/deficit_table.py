"""The table of the deficit probes (deficit_probe.py): per variant, L2 avg / col avg over the seeds
that ran it (mean ± s.d.), and the share of the gap between `main`'s ego-status MLP and its planner
on ground truth (same seeds) that the variant closes:

    python results/reference/probe_perception/deficit_table.py"""
import json
from pathlib import Path
import numpy as np

here = Path(__file__).resolve().parent
ref = here.parent / "main" / "runs"


def metrics(folder):
    m = json.loads((folder / "metrics.json").read_text())
    return m["l2_avg"], m["col_avg"]


variants = {}
for folder in sorted(f for f in here.glob("baseline__seed*_deficit_*") if (f / "metrics.json").exists()):
    seed = int(folder.name.split("__seed")[1].split("_")[0])
    variants.setdefault(folder.name.split("_deficit_")[1], {})[seed] = metrics(folder)
rows = {"ego_mlp": "ego-status MLP", "baseline": "`main`'s baseline (reads all)", "gt_perception": "planner on ground truth"}
print("| planner reads | seeds | L2 avg (m) | col avg (%) | L2 gap closed % | col gap closed % |\n|:--|--|--|--|--|--|")
order = ["decoded", "classes", "velocity", "classes+velocity", "classes+velocity+vertices"]
for name in list(rows) + sorted(variants, key=lambda v: order.index(v) if v in order else len(order)):
    per_seed = variants.get(name) or {s: metrics(ref / f"{name}__seed{s}") for s in range(3)}
    seeds = sorted(per_seed)
    values = np.array([per_seed[s] for s in seeds])
    ego = np.array([metrics(ref / f"ego_mlp__seed{s}") for s in seeds])
    gt = np.array([metrics(ref / f"gt_perception__seed{s}") for s in seeds])
    closed = 100 * (ego.mean(0) - values.mean(0)) / (ego.mean(0) - gt.mean(0))
    label = rows.get(name, "decoded elements" if name == "decoded" else f"decoded, true {name.replace('+', ', ')}")
    print(f"| {label} | {','.join(map(str, seeds))} | {values[:, 0].mean():.3f} ± {values[:, 0].std(ddof=1) if len(seeds) > 1 else 0:.3f} "
          f"| {values[:, 1].mean():.3f} ± {values[:, 1].std(ddof=1) if len(seeds) > 1 else 0:.3f} | {closed[0]:.0f} | {closed[1]:.0f} |")
