"""The plans an ensemble could give, scored by the tables' metric: each planner's top mode alone, the
ensemble's (the mean of its planners' top modes: what the tables score), and the mean over planners
of each planner's modes weighted by softmax(mode logits / T), and the minimum-risk mode (the one whose expected distance,
mean over waypoints, to the modes under softmax(mode logits) is least) of each planner, averaged over
planners, or of all planners' modes pooled; on the test and the hard split.

    python results/reference/probes/plan_variants.py RUN [RUN ...]    # instrument runs
"""
import sys
from pathlib import Path

import numpy as np
import torch

from uniuncer_mini.evaluation.metrics import per_scene_planning, planning_metrics
from uniuncer_mini.experiment.run import datasets, load_model
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
TEMPERATURES, BATCH = (1.0, 0.5, 0.25), 250


def min_risk_mode(trajectories, probs):
    """(B, T, 2): of modes (B, K, T, 2) with probabilities (B, K), the one least far in expectation
    from the others (mean L2 over waypoints)."""
    distance = (trajectories[:, :, None] - trajectories[:, None]).norm(dim=-1).mean(-1)  # (B, K, K)
    risk = (distance * probs[:, None]).sum(-1)
    return trajectories[torch.arange(len(risk)), risk.argmin(-1)]


for run in map(Path, sys.argv[1:]):
    cfg, model = load_model(run)
    data = datasets(cfg, progress=False)
    for split in ("test", "hard"):
        scenes, plans = data[split], {}
        with torch.no_grad():
            for start in range(0, len(scenes["raster"]), BATCH):
                batch = to_batch(scenes, slice(start, start + BATCH), keys=model.batch_keys)
                out = model.planner(**model.planner_inputs(batch))
                scene, command = torch.arange(len(batch["command"])), batch["command"].long()
                variants = {f"planner {m}": model.select_plan(o, batch["command"]) for m, o in enumerate(out["members"])}
                variants["ensemble (top modes)"] = model.select_plan(out, batch["command"])
                for t in TEMPERATURES:
                    weighted = [((o["mode_logits"][scene, command] / t).softmax(-1)[..., None, None]
                                 * o["trajectories"][scene, command]).sum(1) for o in out["members"]]
                    variants[f"score-weighted modes, T={t}"] = torch.stack(weighted).mean(0)
                modes = [o["trajectories"][scene, command] for o in out["members"]]
                probs = [o["mode_logits"][scene, command].softmax(-1) for o in out["members"]]
                variants["min-risk mode of each planner, mean"] = torch.stack(
                    [min_risk_mode(m, p) for m, p in zip(modes, probs)]).mean(0)
                variants["min-risk mode of the pooled modes"] = min_risk_mode(torch.cat(modes, 1),
                                                                              torch.cat(probs, 1) / len(probs))
                for name, plan in variants.items():
                    plans.setdefault(name, []).append(plan.numpy())
        for name, p in plans.items():
            m = planning_metrics(per_scene_planning(np.concatenate(p), scenes))
            print(f"{run.name} {split} {name}: L2 {m['l2_avg']:.3f}, col {m['col_avg']:.3f}", flush=True)
