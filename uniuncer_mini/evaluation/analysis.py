"""Uncertainty analysis of a trained model on a test split, against what the world knows: one
record per matched vertex and axis (predicted mu and b, the true vertex, the world's true noise
scale, and why the world made that vertex noisy), reliability curves and PIT values from those
records, and the uncertainty-aware gate's weights per scene. Notebook 05 draws them."""
from __future__ import annotations

import numpy as np
import pandas as pd
import torch

from ..models import laplace
from ..models.interface import to_batch
from ..models.matching import gather_matched
from ..world.scenario import EVENTS

# why a vertex is noisier than its range alone makes it, per branch (the world's flags, sensor.py)
CAUSES = {"map": ("worn paint", "occluded"), "agent": ("stage2 artefact", "occluded", "far side")}
LEVELS = np.linspace(0.05, 0.95, 19)  # nominal coverage of the central intervals of a reliability curve


def _causes(branch: str, data: dict, scene: np.ndarray, element: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    """The first cause that applies to each vertex (CAUSES order), else "range only"."""
    if branch == "map":
        flags = [~data["map_evidence"][scene, element, vertex], data["map_occluded"][scene, element, vertex]]
    else:
        flags = [data["agent_artefact"][scene, element] > 0, data["agent_occluded"][scene, element, vertex],
                 ~data["agent_seen"][scene, element, vertex]]
    cause = np.full(len(scene), "range only", dtype=object)
    for name, flag in reversed(list(zip(CAUSES[branch], flags))):  # the first cause wins
        cause[np.asarray(flag, bool)] = name
    return cause


@torch.no_grad()
def vertex_records(model, data: dict, batch_size: int = 64) -> dict[str, pd.DataFrame]:
    """Per branch with a Laplace head ("map", "agent"): one row per matched vertex and axis with
    scene, element (ground-truth slot), vertex, axis, mu, b, y (true), scale (the world's true b),
    range (m from the ego), cause, pit (F(y) under Laplace(mu, b)) and error |y - mu|."""
    model.eval()
    k = model.agent_vertex_count
    parts = {"map": [], "agent": []}
    for start in range(0, len(data["raster"]), batch_size):
        batch = to_batch(data, slice(start, start + batch_size))
        out = model(batch)
        for branch, vertices, gt in (("map", "map_mu", "map_points"), ("agent", "agent_vertices", "agent_vertices")):
            if out[f"{branch}_b"] is None:
                continue
            b_i, q_i, g_i, (y, scale) = gather_matched(out[f"{branch}_matches"], batch[gt], batch[f"{branch}_scale"])
            mu, b = out[vertices][b_i, q_i], out[f"{branch}_b"][b_i, q_i]
            first = 0
            if branch == "agent":  # the Laplace head covers the last k vertices (4 corners + centre, or the centre)
                first = y.shape[1] - k
                mu, y, scale = mu[:, first:], y[:, first:], scale[:, first:]
            n_v = mu.shape[1]
            rows = {"scene": np.repeat(b_i.numpy() + start, n_v * 2), "element": np.repeat(g_i.numpy(), n_v * 2),
                    "vertex": np.tile(np.repeat(np.arange(first, first + n_v), 2), len(b_i)),
                    "axis": np.tile([0, 1], len(b_i) * n_v)}
            rows.update({name: value.reshape(-1).numpy() for name, value in (("mu", mu), ("b", b), ("y", y),
                                                                             ("scale", scale))})
            rows["range"] = np.repeat(y.norm(dim=-1).reshape(-1).numpy(), 2)
            parts[branch].append(pd.DataFrame(rows))
    records = {}
    for branch, frames in parts.items():
        if not frames:
            continue
        df = pd.concat(frames, ignore_index=True)
        df["cause"] = _causes(branch, data, df["scene"].to_numpy(), df["element"].to_numpy(), df["vertex"].to_numpy())
        df["pit"] = laplace.pit(df["mu"].to_numpy(), df["b"].to_numpy(), df["y"].to_numpy())
        df["error"] = (df["y"] - df["mu"]).abs()
        records[branch] = df
    return records


def reliability(pit: np.ndarray, levels: np.ndarray = LEVELS) -> np.ndarray:
    """Observed coverage of the central intervals of nominal coverage `levels`, from PIT values."""
    return np.array([laplace.coverage(pit, p) for p in levels])


@torch.no_grad()
def gate_weights(model, data: dict, batch_size: int = 64) -> np.ndarray:
    """The gate's weights of every scene: (N, T) per history step (gate_target "temporal"), or
    (N, T, L) per step and ego-status feature ("ego"), of an ensemble the mean of its planners';
    ValueError for a model without the gate."""
    model.eval()
    weights = []
    for start in range(0, len(data["raster"]), batch_size):
        gate = model(to_batch(data, slice(start, start + batch_size)))["gate"]
        if gate is None:  # what every planner says, a single one or an ensemble
            raise ValueError("the model has no uncertainty-aware gate (uncer_gate=False)")
        weights.append(gate.numpy())
    return np.concatenate(weights)


def gate_table(model, splits: dict) -> pd.DataFrame:
    """One row per scene of every split (name -> dataset): its gate weights (as gate_weights gives
    them), event, number of artefacts (smeared or duplicated agents and phantoms) and the mean
    true scale of its agents' vertices (0 for a scene without agents), sorted by that scale."""
    frames = []
    for split, data in splits.items():
        valid = data["agent_class"] >= 0
        scale = np.where(valid[..., None, None], data["agent_scale"], np.nan).reshape(len(valid), -1)
        frames.append(pd.DataFrame({
            "split": split, "event": [EVENTS[int(e)] for e in data["event"]],
            "artefacts": (data["agent_artefact"] > 0).sum(1) + (data["phantom_kind"] >= 0).sum(1),
            "agent scale": np.nanmean(np.where(np.isnan(scale).all(1, keepdims=True), 0.0, scale), 1),
            "weights": list(gate_weights(model, data))}))
    return pd.concat(frames, ignore_index=True).sort_values("agent scale", kind="stable")
