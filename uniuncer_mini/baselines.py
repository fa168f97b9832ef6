"""Planners that cost nothing, and the world statistics built on them."""
from __future__ import annotations

import numpy as np

from .config import LAYOUTS
from .observe import COMMANDS, N_FUT

HORIZONS = (2, 4, 6)  # future steps at 1 s, 2 s, 3 s (2 Hz)


def constant_velocity(ego_status: np.ndarray) -> np.ndarray:
    """(N, 6, 2) waypoints extrapolating the current velocity (vx, vy of the last history step)."""
    t = 0.5 * np.arange(1, N_FUT + 1)
    return ego_status[:, -1, None, 4:6] * t[None, :, None]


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
