"""The planning loss's clearance term (plan_clearance) against a brute-force distance, and its wiring."""
import csv

import numpy as np
import pytest
import torch

from uniuncer_mini.experiment import run
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.geometry import EGO_WIDTH, box_corners, points_in_any_polygon, yaw_from_trajectory
from uniuncer_mini.models.losses import (CLEARANCE_MARGIN, EGO_DISK_OFFSETS, clearance_shortfall,
                                         planning_target_mode, planning_terms)


def _scenes(seed=0, B=4, A=3, T=6):
    rng = np.random.default_rng(seed)
    traj = np.cumsum(rng.normal([2, 0], [0.5, 0.3], (B, T, 2)), 1)  # moving plans: no standstill rule
    future = np.concatenate([traj[:, None] + rng.normal(0, 2.5, (B, A, T, 2)), rng.uniform(-3, 3, (B, A, T, 1))], -1)
    size = rng.uniform([0.6, 0.6], [2.5, 6.0], (B, A, 2))
    valid = rng.uniform(size=(B, A)) < 0.8
    return traj, future, size, valid


def test_the_shortfall_is_the_brute_force_room_from_the_ego_disks_to_the_nearest_box():
    """Oracle: each ego disk's signed distance to each agent's box from 8 000 points on the box's
    edges (negative inside, by point-in-polygon), less the disk's radius, short of the margin."""
    traj, future, size, valid = _scenes()
    got = clearance_shortfall(*map(torch.tensor, (traj, future, size, valid))).numpy()
    yaw, u = yaw_from_trajectory(traj), np.linspace(0, 1, 2001)
    want, (B, A, T) = np.zeros(got.shape), future.shape[:3]
    for b, t, a in np.ndindex(B, T, A):
        if not valid[b, a]:
            continue
        box = box_corners(*future[b, a, t, :2], *size[b, a], future[b, a, t, 2])
        edges = np.concatenate([box[i] + u[:, None] * (box[(i + 1) % 4] - box[i]) for i in range(4)])
        for offset in EGO_DISK_OFFSETS.numpy():
            centre = traj[b, t] + offset * np.array([np.cos(yaw[b, t]), np.sin(yaw[b, t])])
            d = np.linalg.norm(edges - centre, axis=1).min() * (-1 if points_in_any_polygon(centre[None], [box])[0] else 1)
            want[b, t] = max(want[b, t], CLEARANCE_MARGIN - (d - EGO_WIDTH / 2))
    assert 0.2 < (want > 0).mean() < 1  # the draw has plans with room and plans without
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_descending_the_shortfall_moves_a_plan_out_of_an_agents_way():
    plan = torch.tensor([[[5.0 * (t + 1), 0.0] for t in range(6)]], requires_grad=True)
    future = torch.tensor([[[[15.0, 0.3, 0.0]] * 6]])               # a car parked on the plan's path
    size, valid = torch.tensor([[[1.9, 4.5]]]), torch.tensor([[True]])
    optimiser = torch.optim.SGD([plan], lr=0.1)
    start = clearance_shortfall(plan, future, size, valid).sum().item()
    for _ in range(200):
        optimiser.zero_grad()
        clearance_shortfall(plan, future, size, valid).sum().backward()
        optimiser.step()
    assert start > 1 and clearance_shortfall(plan, future, size, valid).sum().item() == 0


def test_the_term_weighs_the_trained_mode_only_and_is_absent_at_weight_zero():
    rng = np.random.default_rng(1)
    B, K, T = 4, 3, 6
    anchors = torch.tensor(rng.normal(0, 2, (3, K, T, 2)), dtype=torch.float32)
    out = {"trajectories": torch.tensor(rng.normal(0, 5, (B, 3, K, T, 2)), dtype=torch.float32),
           "mode_logits": torch.zeros(B, 3, K), "prior": torch.zeros(B, T, 2)}
    _, future, size, valid = _scenes(2, B=B)
    batch = {"command": torch.tensor([0, 1, 2, 1]), "ego_future": torch.tensor(rng.normal(0, 5, (B, T, 3)), dtype=torch.float32),
             "agent_future": torch.tensor(future, dtype=torch.float32), "agent_size": torch.tensor(size, dtype=torch.float32),
             "agent_class": torch.tensor(np.where(valid, 1, -1))}
    plain = planning_terms(anchors, out, batch)
    assert set(plain) == {"plan_reg", "plan_cls"}
    weighted = planning_terms(anchors, out, batch, clearance=2.0)
    best = planning_target_mode(out, anchors, batch["command"], batch["ego_future"])
    chosen = out["trajectories"][torch.arange(B), batch["command"], best]
    want = 2.0 * clearance_shortfall(chosen, batch["agent_future"], batch["agent_size"], batch["agent_class"] >= 0).mean()
    assert weighted["plan_clearance"] > 0 and torch.allclose(weighted["plan_clearance"], want)
    assert all(torch.equal(weighted[k], plain[k]) for k in plain)


@pytest.mark.parametrize("perception", ["sensor", "learned"])
def test_a_run_with_plan_clearance_logs_the_term_in_both_stages(perception, tmp_path):
    run.run_experiment(RunConfig(preset="smoke", perception=perception, epochs=1, planner_epochs=1, plan_clearance=1.0,
                                 out=str(tmp_path)), progress=False)
    with open(tmp_path / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["stage"] for r in rows] == ["1", "2"]
    assert all(float(r["plan_clearance"]) >= 0 for r in rows)
