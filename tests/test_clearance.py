"""The planning loss's clearance term (plan_clearance) against a brute-force distance, the mode the
scores learn (mode_score) against a brute-force choice, and their wiring."""
import csv

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from uniuncer_mini.experiment import run
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.geometry import EGO_WIDTH, box_corners, points_in_any_polygon, yaw_from_trajectory
from uniuncer_mini.models.losses import (CLEARANCE_KEYS, CLEARANCE_MARGIN, EGO_DISK_OFFSETS, SAFETY_WEIGHT,
                                         clearance_shortfall, planning_target_mode, planning_terms, scored_mode)
from uniuncer_mini.models.model import InstrumentPlanner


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


def _planning_case(seed=1, B=4, K=3, T=6):
    rng = np.random.default_rng(seed)
    anchors = torch.tensor(rng.normal(0, 2, (3, K, T, 2)), dtype=torch.float32)
    out = {"trajectories": torch.tensor(rng.normal(0, 5, (B, 3, K, T, 2)), dtype=torch.float32),
           "mode_logits": torch.tensor(rng.normal(0, 1, (B, 3, K)), dtype=torch.float32), "prior": torch.zeros(B, T, 2)}
    _, future, size, valid = _scenes(2, B=B)
    batch = {"command": torch.tensor([0, 1, 2, 1]), "ego_future": torch.tensor(rng.normal(0, 5, (B, T, 3)), dtype=torch.float32),
             "agent_future": torch.tensor(future, dtype=torch.float32), "agent_size": torch.tensor(size, dtype=torch.float32),
             "agent_class": torch.tensor(np.where(valid, 1, -1))}
    return anchors, out, batch


@pytest.mark.parametrize("mode_score", ["plan", "safe_plan"])
def test_the_scores_learn_the_nearest_plan_or_the_nearest_once_lacking_room_counts(mode_score):
    """Oracle: a loop over each scene's modes (mean L2 to the expert, plus SAFETY_WEIGHT x the mean
    shortfall of that mode alone); the regression stays on the anchor's mode."""
    anchors, out, batch = _planning_case()
    i, command = torch.arange(4), batch["command"]
    modes = out["trajectories"][i, command]
    want = []
    for b in range(4):
        cost = [(modes[b, k] - batch["ego_future"][b, :, :2]).norm(dim=-1).mean().item() for k in range(modes.shape[1])]
        if mode_score == "safe_plan":
            cost = [c + SAFETY_WEIGHT * clearance_shortfall(modes[b, k][None], batch["agent_future"][b][None],
                                                            batch["agent_size"][b][None],
                                                            batch["agent_class"][b][None] >= 0).mean().item()
                    for k, c in enumerate(cost)]
        want.append(int(np.argmin(cost)))
    got = scored_mode(modes, batch["ego_future"], mode_score, batch)
    assert got.tolist() == want
    terms, anchor_terms = (planning_terms(anchors, out, batch, mode_score=m) for m in (mode_score, "anchor"))
    assert torch.allclose(terms["plan_cls"], F.cross_entropy(out["mode_logits"][i, command], torch.tensor(want)))
    assert torch.equal(terms["plan_reg"], anchor_terms["plan_reg"])
    best = planning_target_mode(out, anchors, command, batch["ego_future"])
    assert torch.allclose(anchor_terms["plan_cls"], F.cross_entropy(out["mode_logits"][i, command], best))
    assert want != best.tolist()  # the case tells the targets apart


def test_a_safe_choice_passes_over_the_nearest_plan_when_it_runs_into_an_agent():
    straight = torch.tensor([[5.0 * (t + 1), 0.0] for t in range(6)])
    modes = torch.stack([straight, straight + torch.tensor([0.0, 3.5])])[None]   # (1, 2, 6, 2): on the path, a lane over
    batch = {"agent_future": torch.tensor([[[[15.0, 0.3, 0.0]] * 6]]),            # a car parked on the first one
             "agent_size": torch.tensor([[[1.9, 4.5]]]), "agent_class": torch.tensor([[0]])}
    expert = torch.cat([straight + torch.tensor([0.0, 0.5]), torch.zeros(6, 1)], -1)[None]
    assert scored_mode(modes, expert, "plan", batch).item() == 0
    assert scored_mode(modes, expert, "safe_plan", batch).item() == 1


@pytest.mark.parametrize("mode_score, reads_agents", [("safe_plan", True), ("plan", False), ("anchor", False)])
def test_a_planner_whose_scores_weigh_room_reads_the_agents_futures_in_training(mode_score, reads_agents):
    model = InstrumentPlanner(RunConfig(perception="sensor", mode_score=mode_score).model_config(), torch.zeros(3, 6, 6, 2))
    assert (set(CLEARANCE_KEYS) <= set(model.planning_keys)) == reads_agents


@pytest.mark.parametrize("perception, mode_score", [("sensor", "safe_plan"), ("learned", "anchor")])
def test_a_run_with_plan_clearance_logs_the_term_in_both_stages(perception, mode_score, tmp_path):
    run.run_experiment(RunConfig(preset="smoke", perception=perception, epochs=1, planner_epochs=1, plan_clearance=1.0,
                                 mode_score=mode_score, out=str(tmp_path)), progress=False)
    with open(tmp_path / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["stage"] for r in rows] == ["1", "2"]
    assert all(float(r["plan_clearance"]) >= 0 for r in rows)
