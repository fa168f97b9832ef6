"""The one interface every planner answers, and how a dataset reaches it.

A planner (baselines.ConstantVelocity, baselines.EgoMLP, model.MiniSparseDrive, model.InstrumentPlanner,
planner.PlannerEnsemble inside them) is a torch module with

    perceives                       True when forward also returns perception (detections, b)
    forward(batch) -> out           out["trajectories"] (B, 3 commands, K modes, T, 2),
                                    out["mode_logits"] (B, 3, K), out["planner_inputs"]
    planner_inputs(batch) -> dict   what its planner stage reads (cached when perception is frozen)
    training_inputs(inputs, batch)  what its planner reads in a training step, from those inputs (the
                                    same, but where training redraws them: an instrument row's fresh_noise
                                    or b_jitter)
    select_plan(out, command)       (B, T, 2): the plan for each scene's driving command
    loss_terms(out, batch) -> dict  named scalar losses; their sum is what training minimises
    planner                         the module the planner-only stage trains (on cached planner_inputs)
    planning_loss(out, batch)       the planning terms alone, of planner(**planner_inputs)'s out
    planning_keys                   the batch keys planning_loss reads
    batch_keys                      the dataset arrays forward and loss_terms read: to_batch makes only
                                    these (an instrument row or ego-status planner never reads the raster,
                                    whose float copy is most of a batch)

so training (experiment.train) and evaluation (evaluation.evaluate) never ask which one it is. A
planner with no parameters (constant velocity) is simply not trained.
"""
from __future__ import annotations

import numpy as np
import torch

PLANNING_KEYS = ("ego_future", "command")  # what every planning loss reads from a batch
BATCH_KEYS = ("raster", "ego_status", "ego_future", "command", "map_class", "map_points", "map_noisy", "map_scale",
              "agent_class", "agent_box", "agent_vertices", "agent_noisy", "agent_scale", "agent_velocity",
              "agent_velocity_measured", "agent_future", "agent_size")


def to_batch(data: dict, index, device: str = "cpu", keys: tuple[str, ...] = BATCH_KEYS) -> dict:
    """Torch tensors of the scenes `index`, the arrays `keys` (default every one a planner may read):
    the raster as float in [0, 1], the rest as stored."""
    batch = {k: torch.as_tensor(np.asarray(data[k][index])) for k in keys}
    if "raster" in batch:
        batch["raster"] = batch["raster"].float() / 255.0
    return {k: v.to(device) for k, v in batch.items()}


@torch.no_grad()
def predict_plans(model, data: dict, batch_size: int = 64, device: str = "cpu") -> np.ndarray:
    """(N, T, 2) plans for the expert's command of every scene."""
    model.eval()
    plans = []
    for start in range(0, len(data["raster"]), batch_size):
        batch = to_batch(data, slice(start, start + batch_size), device, model.batch_keys)
        plans.append(model.select_plan(model(batch), batch["command"]).cpu().numpy())
    return np.concatenate(plans)


def select_plan(out: dict, command: torch.Tensor) -> torch.Tensor:
    """(B, T, 2): the highest-scoring mode among those of the given command."""
    i = torch.arange(len(command))
    traj, logits = out["trajectories"][i, command.long()], out["mode_logits"][i, command.long()]
    return traj[i, logits.argmax(-1)]
