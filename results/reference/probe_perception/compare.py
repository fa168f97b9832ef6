"""The probe runs against the reference's rows of the same seed: L2 avg / col avg, the paired
bootstrap change vs the reference baseline and vs the ego-status MLP, and perception quality.

    python results/reference/probe_perception/compare.py [SEED]
"""
import json
import sys
from pathlib import Path

import numpy as np

from uniuncer_mini.evaluation.tables import paired_bootstrap, per_scene_averages

ref = Path("results/reference/main/runs")
seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
rows = {name: ref / f"{name}__seed{seed}" for name in ("ego_mlp", "gt_perception", "baseline")}
here = Path(__file__).resolve().parent
rows.update({p.name: p for p in sorted(here.iterdir())
             if (p / "metrics.json").exists() and json.loads((p / "config.json").read_text())["seed"] == seed})
base = per_scene_averages(ref / f"baseline__seed{seed}")
ego = per_scene_averages(ref / f"ego_mlp__seed{seed}")
for name, folder in rows.items():
    m = json.loads((folder / "metrics.json").read_text())
    avg = per_scene_averages(folder)
    out = [f"{name:24s} L2 {m['l2_avg']:.3f} col {m['col_avg']:.3f}"]
    for label, ref_avg in (("vs baseline", base), ("vs ego", ego)):
        for metric in ("l2_avg", "col_avg"):
            rel, lo, hi = paired_bootstrap(avg[metric][None], ref_avg[metric][None])
            out.append(f"{label} {metric} {rel:+.1f} [{lo:+.1f},{hi:+.1f}]")
    extra = {k: round(m[k], 3) for k in ("agent_precision", "agent_recall", "map_precision", "map_recall", "agent_heading_error", "agent_velocity_error", "agent_vertex_error", "map_vertex_error", "train_s") if k in m}
    print(" | ".join(out), extra)
