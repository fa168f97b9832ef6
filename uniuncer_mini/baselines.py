"""Planners that cost nothing, and the world statistics built on them."""
from __future__ import annotations

import numpy as np
import torch

from .config import LAYOUTS
from .observe import COMMANDS, N_FUT

HORIZONS = (2, 4, 6)  # future steps at 1 s, 2 s, 3 s (2 Hz)


def constant_velocity(ego_status, horizon: int = N_FUT):
    """(N, horizon, 2) waypoints at 2 Hz extrapolating the current velocity (vx, vy of the last
    history step); numpy or torch in, the same out."""
    t = 0.5 * np.arange(1, horizon + 1)
    if isinstance(ego_status, torch.Tensor):
        t = torch.as_tensor(t, dtype=ego_status.dtype)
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


class EgoMLP(torch.nn.Module):
    """The AD-MLP idea: plan from the ego-status history alone (no perception), one trajectory per
    command; scored by the same metric code as the model."""
    perceives = False

    def __init__(self, hidden: int = 128, history: int = 4, features: int = 8, horizon: int = N_FUT):
        super().__init__()
        self.planner = EgoStatusPlanner(hidden, history, features, horizon)

    @staticmethod
    def planner_inputs(batch: dict) -> dict:
        return {"ego_status": batch["ego_status"]}

    def forward(self, batch: dict) -> dict:
        inputs = self.planner_inputs(batch)
        return {**self.planner(**inputs), "planner_inputs": inputs}

    @staticmethod
    def select_plan(out: dict, command: torch.Tensor) -> torch.Tensor:
        return out["trajectories"][torch.arange(len(command)), command.long(), 0]

    def loss_terms(self, out: dict, batch: dict) -> dict:
        plan = self.select_plan(out, batch["command"])
        return {"plan_reg": (plan - batch["ego_future"][..., :2]).abs().mean()}

    planning_loss = loss_terms


class EgoStatusPlanner(torch.nn.Module):
    def __init__(self, hidden: int, history: int, features: int, horizon: int = N_FUT):
        """horizon: waypoints at 2 Hz (6: the open-loop tables' 3 s; 8: the two-stage benchmark's 4 s)."""
        super().__init__()
        self.horizon = horizon
        self.net = torch.nn.Sequential(torch.nn.Linear(history * features, hidden), torch.nn.ReLU(),
                                       torch.nn.Linear(hidden, hidden), torch.nn.ReLU(),
                                       torch.nn.Linear(hidden, len(COMMANDS) * horizon * 2))

    def forward(self, ego_status: torch.Tensor) -> dict:
        traj = self.net(ego_status.flatten(1)).unflatten(-1, (len(COMMANDS), 1, self.horizon, 2))
        return {"trajectories": traj, "mode_logits": torch.zeros(traj.shape[:3])}
