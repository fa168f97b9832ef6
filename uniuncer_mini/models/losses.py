"""Training losses of mini SparseDrive, with the paper's weights.

Each Laplace NLL term replaces an L1 term on the same vertices (L1 is the Laplace NLL with a fixed
scale), so a baseline row and a row with a module differ only by that module:
  static:  baseline 1.0 x L1(vertices);               s_uncer: 0 x L1 + 1.0 x NLL(vertices)
  dynamic: baseline 0.25 x L1(box) + 0.6 x L1(vertices); d_uncer: 0.25 x L1(box) + 0.6 x NLL(vertices)
With b_target "sensor" (ours) a Laplace term becomes L1(mu) + NLL of the sensor's own error at each
vertex under Laplace(0, b): b then learns the sensor's noise scale, not the head's error.
Classification is cross-entropy with a down-weighted "no object" class (DETR); planning is
winner-takes-all L1 on the mode whose anchor is closest to the expert, plus mode classification;
the velocity head is L1 in units of 10 m/s (the same in every row). With plan_clearance (ours, a
training-only term in the spirit of VAD's ego-agent constraint) the planning loss also keeps the
trained mode clear of where the agents truly go: imitation alone teaches a planner to discount an
agent it cannot see well, never to give it room. mode_score says which mode the classification
learns to score highest (MODE_SCORES): the one of the anchor nearest the expert; the one whose
plan is nearest (SparseDrive's PlanningTarget); or the one whose plan is nearest once each metre
of room it lacks to where the agents truly go counts SAFETY_WEIGHT metres (ours), so the choice,
not only the trained mode, learns to give room.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import EGO_CENTRE_SHIFT, EGO_LENGTH, EGO_WIDTH
from .laplace import nll
from .matching import gather_matched
from .planner import AGENT_CLASSES, MAP_CLASSES, VELOCITY_UNIT

NO_OBJECT_WEIGHT = 0.1
OBJECTNESS_POS_WEIGHT = 20.0  # about 5 agent cells among 256
WEIGHTS = {"objectness": 1.0, "map_cls": 1.0, "map_reg": 1.0, "agent_cls": 1.0, "agent_box": 0.25, "agent_reg": 0.6,
           "agent_vel": 0.5, "plan_reg": 1.0, "plan_cls": 1.0}
CLEARANCE_KEYS = ("agent_future", "agent_size", "agent_class")  # what the clearance term reads from a batch
CLEARANCE_MARGIN = 0.5  # metres of room the clearance term asks between the ego's disks and an agent's box
MODE_SCORES = ("anchor", "plan", "safe_plan")  # the mode the classification scores highest (module docstring)
SAFETY_WEIGHT = 10.0  # "safe_plan": metres of distance from the expert that a metre of mean shortfall of room costs
# the ego box (4.084 x 1.85 m) as three disks of its half width, centres along its heading
EGO_DISK_OFFSETS = EGO_CENTRE_SHIFT + torch.tensor([-1.0, 0.0, 1.0]) * (EGO_LENGTH - EGO_WIDTH) / 2


class NonFiniteLoss(RuntimeError):
    """A loss term became NaN or inf; the message names the step and the term."""


def _classification(logits, matches, gt_class, n_classes):
    target = torch.full(logits.shape[:2], n_classes, dtype=torch.long)
    for i, (q, g, _) in enumerate(matches):
        target[i, q] = gt_class[i, g].long()
    weight = torch.ones(n_classes + 1)
    weight[-1] = NO_OBJECT_WEIGHT
    return F.cross_entropy(logits.flatten(0, 1), target.flatten(), weight=weight)


def _vertex_term(mu, b, target, sensor_error=None):
    """Mean NLL (b given) or L1 (b None) over matched vertices and axes; 0 when nothing matched.
    With sensor_error (b_target "sensor", ours): L1 of mu plus the NLL of the sensor's own error
    at each vertex under Laplace(0, b), whose minimiser is the sensor's noise scale, not the head's error."""
    if len(mu) == 0:
        return mu.sum() * 0.0
    if b is None:
        return (mu - target).abs().mean()
    if sensor_error is None:
        return nll(mu, b, target).mean()
    return (mu - target).abs().mean() + nll(torch.zeros_like(b), b, sensor_error).mean()


def _box_params(box):
    return torch.cat([box[..., :4], torch.sin(box[..., 4:5]), torch.cos(box[..., 4:5])], -1)


def planning_target_mode(out: dict, anchors: torch.Tensor, command: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
    """Index of the mode of the expert's command whose anchor (on the kinematic prior) is closest
    (mean L2) to the expert trajectory."""
    a = out["prior"][:, None] + anchors[command.long()]          # (B, K, 6, 2)
    return (a - future[:, None, :, :2]).norm(dim=-1).mean(-1).argmin(-1)


def scored_mode(modes: torch.Tensor, future: torch.Tensor, mode_score: str, batch: dict) -> torch.Tensor:
    """Index (B,) of the mode among a command's predicted modes (B, K, T, 2) that the classification
    of mode_score "plan" or "safe_plan" learns to score highest (module docstring); no gradient."""
    modes = modes.detach()
    cost = (modes - future[:, None, :, :2]).norm(dim=-1).mean(-1)                       # (B, K)
    if mode_score == "safe_plan":
        B, K = cost.shape
        short = clearance_shortfall(modes.flatten(0, 1), batch["agent_future"].repeat_interleave(K, 0),
                                    batch["agent_size"].repeat_interleave(K, 0),
                                    (batch["agent_class"] >= 0).repeat_interleave(K, 0))
        cost = cost + SAFETY_WEIGHT * short.mean(-1).view(B, K)
    return cost.argmin(-1)


def trajectory_headings(traj: torch.Tensor) -> torch.Tensor:
    """Heading (..., T) of each waypoint of (..., T, 2) by central differences with the origin
    prepended, the last by a backward difference (geometry.yaw_from_trajectory without its
    standstill rule: a still plan has room to keep all the same)."""
    full = torch.cat([torch.zeros_like(traj[..., :1, :]), traj], -2)
    diff = torch.cat([full[..., 2:, :] - full[..., :-2, :], full[..., -1:, :] - full[..., -2:-1, :]], -2)
    return torch.atan2(diff[..., 1], diff[..., 0])


def clearance_shortfall(traj: torch.Tensor, agent_future: torch.Tensor, agent_size: torch.Tensor,
                        agent_valid: torch.Tensor, margin: float = CLEARANCE_MARGIN) -> torch.Tensor:
    """How far (m) each waypoint of plans (B, T, 2) falls short of `margin` of room to the nearest
    agent (B, A, T, 3 poses; sizes (B, A, 2) = (w, l); valid (B, A)): relu(margin - gap), (B, T),
    the gap the signed distance from an ego disk to an agent's box less the disk's radius."""
    yaw = trajectory_headings(traj).detach()  # room is made by moving, not by turning on the spot
    heading = torch.stack([yaw.cos(), yaw.sin()], -1)                              # (B, T, 2)
    disks = traj[:, :, None] + EGO_DISK_OFFSETS.to(traj)[:, None] * heading[:, :, None]  # (B, T, 3, 2)
    rel = disks[:, None] - agent_future[:, :, :, None, :2]                          # (B, A, T, 3, 2)
    c, s = agent_future[..., 2].cos()[..., None], agent_future[..., 2].sin()[..., None]
    local = torch.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1).abs()
    half = torch.stack([agent_size[..., 1], agent_size[..., 0]], -1)[:, :, None, None] / 2  # (l, w) / 2
    q = local - half
    signed = q.clamp_min(0).norm(dim=-1) + q.max(-1).values.clamp_max(0)           # (B, A, T, 3)
    short = F.relu(margin - (signed - EGO_WIDTH / 2)).amax(-1)                      # (B, A, T)
    return (short * agent_valid[..., None]).amax(1)


def losses(model, out: dict, batch: dict) -> dict:
    """Weighted loss terms (name -> scalar tensor); their sum is the training loss."""
    terms = {}
    terms["map_cls"] = _classification(out["map_logits"], out["map_matches"], batch["map_class"], MAP_CLASSES)
    sensor = model.cfg.b_target == "sensor"  # b fitted to the sensor's error: the rendered vertices are needed too
    b_i, q_i, _, (target, *noisy) = gather_matched(out["map_matches"], batch["map_points"], *(
        [batch["map_noisy"]] if sensor else []))
    map_b = out["map_b"][b_i, q_i] if out["map_b"] is not None else None
    terms["map_reg"] = _vertex_term(out["map_mu"][b_i, q_i], map_b, target, noisy[0] - target if sensor else None)

    target = model.agent_proposals.heatmap_target(batch["agent_box"], batch["agent_class"])
    terms["objectness"] = F.binary_cross_entropy_with_logits(out["objectness"], target,
                                                             pos_weight=torch.tensor(OBJECTNESS_POS_WEIGHT))
    terms["agent_cls"] = _classification(out["agent_logits"], out["agent_matches"], batch["agent_class"], AGENT_CLASSES)
    b_i, q_i, g_i, (target, *noisy) = gather_matched(out["agent_matches"], batch["agent_vertices"], *(
        [batch["agent_noisy"]] if sensor else []))
    box_pred, box_gt = out["agent_box"][b_i, q_i], batch["agent_box"][b_i, g_i]
    terms["agent_box"] = ((_box_params(box_pred) - _box_params(box_gt)).abs().mean() if len(b_i)
                          else box_pred.sum() * 0.0)
    k = model.agent_vertex_count
    agent_b = out["agent_b"][b_i, q_i] if out["agent_b"] is not None else None
    terms["agent_reg"] = _vertex_term(out["agent_vertices"][b_i, q_i][:, -k:], agent_b, target[:, -k:],
                                      (noisy[0] - target)[:, -k:] if sensor else None)
    velocity = out["agent_velocity"][b_i, q_i]
    terms["agent_vel"] = ((velocity - batch["agent_velocity"][b_i, g_i]).abs().mean() / VELOCITY_UNIT if len(b_i)
                          else velocity.sum() * 0.0)
    return ({name: WEIGHTS[name] * value for name, value in terms.items()}
            | planning_terms(model.anchors, out, batch, model.cfg.plan_clearance, model.cfg.mode_score))


def planning_terms(anchors: torch.Tensor, out: dict, batch: dict, clearance: float = 0.0,
                   mode_score: str = "anchor") -> dict:
    """Winner-takes-all L1 on the mode of the expert's command nearest the expert, and mode
    classification (of that mode, or of the one mode_score names): the whole loss of a planner
    without perception heads; of an ensemble (planner.PlannerEnsemble), the mean of its members'
    terms; of a cascade, the sum of its layers'. clearance > 0: plus that weight times the mean
    clearance_shortfall of the trained mode. clearance > 0 and mode_score "safe_plan" need
    agent_future, agent_size and agent_class in the batch."""
    if "members" in out:
        terms = [planning_terms(anchors, member, batch, clearance, mode_score) for member in out["members"]]
        return {name: sum(t[name] for t in terms) / len(terms) for name in terms[0]}
    if "layers" in out:  # a cascade (diffusion.DiffusionPlanner): every layer is supervised, the terms summed
        terms = [planning_terms(anchors, layer | {"prior": out["prior"]}, batch, clearance, mode_score)
                 for layer in out["layers"]]
        return {name: sum(t[name] for t in terms) for name in terms[0]}
    command = batch["command"].long()
    best = planning_target_mode(out, anchors, command, batch["ego_future"])
    i = torch.arange(len(command))
    chosen = out["trajectories"][i, command, best]
    scored = best if mode_score == "anchor" else scored_mode(out["trajectories"][i, command], batch["ego_future"],
                                                             mode_score, batch)
    terms = {"plan_reg": (chosen - batch["ego_future"][..., :2]).abs().mean(),
             "plan_cls": F.cross_entropy(out["mode_logits"][i, command], scored)}
    terms = {name: WEIGHTS[name] * value for name, value in terms.items()}
    if clearance > 0:
        terms["plan_clearance"] = clearance * clearance_shortfall(
            chosen, batch["agent_future"], batch["agent_size"], batch["agent_class"] >= 0).mean()
    return terms


def check_finite(terms: dict, step: int) -> None:
    for name, value in terms.items():
        if not torch.isfinite(value):
            raise NonFiniteLoss(f"training stopped at step {step}: loss term {name!r} is {value.item()}")
