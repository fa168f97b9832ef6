"""Evaluation of a trained planner on held-out scenes: open-loop planning, perception quality,
uncertainty scores against the true vertices and the world's true noise scale, efficiency."""
from __future__ import annotations

import time

import numpy as np
import torch

from ..models import laplace
from ..models.interface import predict_plans, to_batch
from ..models.matching import gather_matched
from ..models.planner import AGENT_CLASSES, MAP_CLASSES
from .metrics import detection_quality, per_scene_planning, planning_metrics


@torch.no_grad()
def model_outputs(model, data: dict, batch_size: int = 64) -> dict:
    """One pass over the scenes: the plans (N, 6, 2) for the expert's command and, per branch,
    detections per scene (for precision / recall) and the matched (mu, b, true vertex, true
    scale) of every vertex (for the uncertainty scores)."""
    model.eval()
    out = {br: {"pred": [], "keep": [], "gt": [], "mu": [], "b": [], "y": [], "scale": []} for br in ("map", "agent")}
    out["plan"], out["velocity_error"], out["heading_error"] = [], [], []
    k = model.agent_vertex_count
    for start in range(0, len(data["raster"]), batch_size):
        batch = to_batch(data, slice(start, start + batch_size))
        o = model(batch)
        out["plan"].append(model.select_plan(o, batch["command"]).numpy())
        b_i, q_i, g_i, _ = gather_matched(o["agent_matches"])
        out["velocity_error"].append((o["agent_velocity"][b_i, q_i] - batch["agent_velocity"][b_i, g_i]).norm(dim=-1).numpy())
        turn = o["agent_box"][b_i, q_i, 4] - batch["agent_box"][b_i, g_i, 4]
        out["heading_error"].append(torch.atan2(torch.sin(turn), torch.cos(turn)).abs().rad2deg().numpy())
        for br, n_cls, verts, gt_verts in (("map", MAP_CLASSES, "map_mu", "map_points"),
                                           ("agent", AGENT_CLASSES, "agent_vertices", "agent_vertices")):
            keep = o[f"{br}_logits"].argmax(-1) < n_cls
            gt_class = batch[f"{br}_class"]
            for i in range(len(keep)):
                out[br]["pred"].append(o[verts][i].numpy())
                out[br]["keep"].append(keep[i].numpy())
                out[br]["gt"].append(batch[gt_verts][i][gt_class[i] >= 0].numpy())
            if o[f"{br}_b"] is None:
                continue
            b_i, q_i, _, (target, scale) = gather_matched(o[f"{br}_matches"], batch[gt_verts], batch[f"{br}_scale"])
            mu = o[verts][b_i, q_i]
            if br == "agent":
                mu, target, scale = mu[:, -k:], target[:, -k:], scale[:, -k:]
            for name, value in (("mu", mu), ("b", o[f"{br}_b"][b_i, q_i]), ("y", target), ("scale", scale)):
                out[br][name].append(value.numpy())
    out["plan"] = np.concatenate(out["plan"])
    return out


def recalibration_factors(model, val: dict, val_hard: dict | None = None) -> dict:
    """{metric suffix: {branch: factor}}: "_recal" the laplace.recalibration_factor of each branch's
    matched vertices in the validation scenes `val`, and with `val_hard` (validation scenes of the
    hard split) "_recal_both", one factor fitted on both splits (laplace.joint_recalibration_factor).
    {} without a Laplace head, without a pass over the scenes."""
    if not (model.perceives and (model.cfg.s_uncer or model.cfg.d_uncer)):
        return {}
    splits = [val] if val_hard is None else [val, val_hard]
    arrays = []
    for data in splits:
        outputs = model_outputs(model, data)
        arrays.append({br: [np.concatenate(outputs[br][n]) for n in ("mu", "b", "y")]
                       for br in ("map", "agent") if outputs[br]["mu"]})
    branches = [br for br in arrays[0] if all(br in a and a[br][0].size for a in arrays)]
    factors = {"_recal": {br: laplace.recalibration_factor(*arrays[0][br]) for br in branches}}
    if val_hard is not None:
        factors["_recal_both"] = {br: laplace.joint_recalibration_factor([a[br] for a in arrays]) for br in branches}
    return factors


def perception_metrics(outputs: dict, factors: dict | None = None) -> dict:
    """Detection quality and velocity / heading errors; per branch with b its uncertainty scores
    and, given factors (recalibration_factors of validation scenes), per recalibration the factor
    and the coverage with b times it (`_recal_factor`, `_cov50_recal`, `_cov90_recal`, and the
    same with `_recal_both`)."""
    metrics = {}
    for name in ("velocity_error", "heading_error"):  # m/s and degrees, over matched agents
        errors = np.concatenate(outputs[name])
        metrics["agent_" + name] = float(errors.mean()) if len(errors) else float("nan")
    for br, symmetric in (("map", True), ("agent", False)):
        o = outputs[br]
        q = detection_quality(o["pred"], o["keep"], o["gt"], symmetric)
        metrics.update({f"{br}_{name}": value for name, value in q.items()})
        if o["mu"]:
            arrays = {name: np.concatenate(o[name]) for name in ("mu", "b", "y", "scale")}
            s = laplace.scores(arrays["mu"], arrays["b"], arrays["y"], arrays["scale"])
            metrics.update({f"{br}_{name}": value for name, value in s.items()})
            for suffix, by_branch in (factors or {}).items():
                if br in by_branch:
                    u = laplace.pit(arrays["mu"], by_branch[br] * arrays["b"], arrays["y"])
                    metrics.update({f"{br}{suffix}_factor": by_branch[br], f"{br}_cov50{suffix}": laplace.coverage(u, 0.5),
                                    f"{br}_cov90{suffix}": laplace.coverage(u, 0.9)})
    return metrics


@torch.inference_mode()
def efficiency(model, data: dict, repeats: int = 30) -> dict:
    """Parameters (millions) and frames per second at batch 1 (median latency over `repeats`)."""
    model.eval()
    params = sum(p.numel() for p in model.parameters())
    if model.perceives and model.cfg.uncertainty_source == "predicted":
        batch = {k: v for k, v in to_batch(data, slice(0, 1)).items() if k in ("raster", "ego_status")}
    else:
        batch = to_batch(data, slice(0, 1))  # oracle uncertainty and instruments read the dataset
    model(batch)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model(batch)
        times.append(time.perf_counter() - t0)
    return {"params_m": params / 1e6, "fps": 1.0 / float(np.median(times))}


def evaluate(model, data: dict, speed: bool = True, factors: dict | None = None) -> tuple[dict, dict]:
    """(metrics, per-scene arrays) of a trained planner (models.interface); speed: also its
    parameters and frames per second; factors: perception_metrics'."""
    outputs = model_outputs(model, data) if model.perceives else None
    plans = predict_plans(model, data) if outputs is None else outputs["plan"]
    per_scene = per_scene_planning(plans, data)
    metrics = planning_metrics(per_scene)
    if outputs is not None:
        metrics.update(perception_metrics(outputs, factors))
    if speed:
        metrics.update(efficiency(model, data))
    per_scene["plan"] = plans.astype(np.float32)
    return metrics, per_scene
