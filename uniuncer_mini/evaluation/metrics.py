"""Open-loop planning metrics (nuScenes convention, REFERENCE.md section 3) and perception quality.

Planning: L2 and collision rate per future step; "at t" in the ST-P3 convention is the mean of the
per-step values up to t, "avg" the mean of the 1 s / 2 s / 3 s entries; the `_step` names hold the
value at the step itself (UniAD's convention). A collision counts only at steps where the expert's
own trajectory does not collide. Collision rates are in percent.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..geometry import trajectory_collisions
from ..models.baselines import constant_velocity
from ..world.config import LAYOUTS
from ..world.observe import COMMANDS

HARD_PREFIX = "hard_"  # names of the metrics and per-scene arrays of the hard test split (stage2 scenes)
PERCEPTION_THRESHOLD = 1.0  # metres of mean vertex error for a matched prediction to count as found
HORIZONS = (2, 4, 6)  # future steps at 1 s, 2 s, 3 s (2 Hz)


def l2_per_step(plan: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(N, T) Euclidean distance between planned and true waypoints."""
    return np.linalg.norm(plan[..., :2] - gt[..., :2], axis=-1)


def stp3(per_step: np.ndarray) -> dict:
    """ST-P3 convention: the value at t is the mean over the steps up to t, "avg" the mean of those at
    1/2/3 s. per_step: (T,) already averaged over scenes."""
    out = {f"{h // 2}s": float(np.mean(per_step[:h])) for h in HORIZONS}
    out["avg"] = float(np.mean([out["1s"], out["2s"], out["3s"]]))
    return out


def world_statistics(data: dict) -> dict:
    """Layout and command mix, how often the expert departs from constant velocity, and the
    constant-velocity L2 (ST-P3 and per-step)."""
    cv = constant_velocity(data["ego_status"])
    l2 = l2_per_step(cv, data["ego_future"])
    n = len(l2)
    mean_step = l2.mean(axis=0)
    return {
        "scenes": n,
        "layout_share": {name: float(np.mean(data["layout"] == k)) for k, name in enumerate(LAYOUTS)},
        "command_share": {name: float(np.mean(data["command"] == k)) for k, name in enumerate(COMMANDS)},
        "departs_from_cv_share": float(np.mean(l2[:, -1] > 1.0)),
        "cv_l2_stp3": stp3(mean_step),
        "cv_l2_step": {f"{h // 2}s": float(mean_step[h - 1]) for h in HORIZONS},
    }


def per_scene_planning(plan: np.ndarray, data: dict) -> dict:
    """Per scene and step: l2 (N, 6) in metres, collision (N, 6) bool, and expert_collision (N, 6)."""
    valid = np.repeat((data["agent_class"] >= 0)[..., None], plan.shape[1], axis=-1)
    args = (data["agent_future"], data["agent_size"], valid)
    return {"l2": l2_per_step(plan, data["ego_future"]),
            "collision": trajectory_collisions(plan, *args),
            "expert_collision": trajectory_collisions(data["ego_future"][..., :2], *args)}


def planning_metrics(per_scene: dict) -> dict:
    """l2_1s .. col_avg (ST-P3) and the same with suffix _step, from per_scene_planning's arrays."""
    l2_step = per_scene["l2"].mean(axis=0)
    # as SparseDrive's planning_eval: collisions the expert also has are not counted, over all scenes
    col_step = 100.0 * (per_scene["collision"] & ~per_scene["expert_collision"]).mean(0)
    out = {}
    for name, step in (("l2", l2_step), ("col", col_step)):
        out.update({f"{name}_{k}": v for k, v in stp3(step).items()})
        at = {f"{name}_{h // 2}s_step": float(step[h - 1]) for h in HORIZONS}
        out.update(at, **{f"{name}_avg_step": float(np.mean(list(at.values())))})
    return out


def detection_quality(pred_vertices: list, pred_valid: list, gt_vertices: list, symmetric: bool) -> dict:
    """Precision, recall and mean vertex error (m) of found elements. Per scene, detections
    (pred_valid) are matched one-to-one to ground truth by mean vertex distance (Hungarian); a match
    under PERCEPTION_THRESHOLD is a true positive."""
    tp = n_pred = n_gt = 0
    errors = []
    for pv, keep, gv in zip(pred_vertices, pred_valid, gt_vertices):
        pv = pv[keep]
        n_pred, n_gt = n_pred + len(pv), n_gt + len(gv)
        if len(pv) == 0 or len(gv) == 0:
            continue
        cost = np.linalg.norm(pv[:, None] - gv[None], axis=-1).mean(-1)
        if symmetric:
            cost = np.minimum(cost, np.linalg.norm(pv[:, None] - gv[None, :, ::-1], axis=-1).mean(-1))
        r, c = linear_sum_assignment(cost)
        found = cost[r, c] < PERCEPTION_THRESHOLD
        tp += int(found.sum())
        errors.extend(cost[r, c][found])
    return {"precision": tp / max(n_pred, 1), "recall": tp / max(n_gt, 1),
            "vertex_error": float(np.mean(errors)) if errors else float("nan")}
