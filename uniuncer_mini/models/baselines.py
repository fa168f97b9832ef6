"""The planners that need no perception: constant velocity and the ego-status MLP."""
from __future__ import annotations

import numpy as np
import torch

from ..world.observe import COMMANDS, N_FUT
from .interface import PLANNING_KEYS, select_plan


def constant_velocity(ego_status, horizon: int = N_FUT):
    """(N, horizon, 2) waypoints at 2 Hz extrapolating the current velocity (vx, vy of the last
    history step); numpy or torch in, the same out."""
    t = 0.5 * np.arange(1, horizon + 1)
    if isinstance(ego_status, torch.Tensor):
        t = torch.as_tensor(t, dtype=ego_status.dtype)
    return ego_status[:, -1, None, 4:6] * t[None, :, None]


class EgoStatusOnly(torch.nn.Module):
    """What the planners without perception share (models.interface): they read the ego status."""
    perceives = False
    planning_keys = PLANNING_KEYS
    batch_keys = ("ego_status",) + PLANNING_KEYS
    select_plan = staticmethod(select_plan)

    @staticmethod
    def planner_inputs(batch: dict) -> dict:
        return {"ego_status": batch["ego_status"]}

    @staticmethod
    def training_inputs(inputs: dict, batch: dict) -> dict:
        return inputs


class ConstantVelocity(EgoStatusOnly):
    """constant_velocity as a planner: the same plan for every command, nothing to train."""

    def __init__(self, horizon: int = N_FUT):
        super().__init__()
        self.horizon = horizon

    def forward(self, batch: dict) -> dict:
        inputs = self.planner_inputs(batch)
        plan = constant_velocity(inputs["ego_status"].double(), self.horizon)  # float64, as from numpy
        trajectories = plan[:, None, None].expand(-1, len(COMMANDS), 1, -1, -1)
        return {"trajectories": trajectories, "mode_logits": torch.zeros(trajectories.shape[:3]),
                "planner_inputs": inputs}

    @staticmethod
    def loss_terms(out: dict, batch: dict) -> dict:
        return {}


class EgoMLP(EgoStatusOnly):
    """The AD-MLP idea: plan from the ego-status history alone (no perception), one trajectory per
    command; scored by the same metric code as the model."""

    def __init__(self, hidden: int = 128, history: int = 4, features: int = 8, horizon: int = N_FUT):
        super().__init__()
        self.planner = EgoStatusPlanner(hidden, history, features, horizon)

    def forward(self, batch: dict) -> dict:
        inputs = self.planner_inputs(batch)
        return {**self.planner(**inputs), "planner_inputs": inputs}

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
