"""The planner every perception-based row shares, and the perception it reads.

Perception is a dict of tensors, whoever made it (the BEV decoders of model.MiniSparseDrive, or
`dataset_perception` straight from the dataset for the instrument rows):

    map_points     (B, M, 20, 2)  vertices (m)          map_prob   (B, M, MAP_CLASSES + 1), last = no object
    agent_vertices (B, A, 5, 2)   4 corners + centre    agent_prob (B, A, AGENT_CLASSES + 1)
    agent_velocity (B, A, 2)      m/s
    map_b, agent_b (B, N, V, 2)   Laplace scales, where a branch has them (V: the vertices of agent_b)
    map_query, agent_query (B, N, d)  decoder features, learned perception only (not with planner_reads="decoded")

Each element becomes one token (an MLP of its geometry, class probabilities and velocity, plus its
decoder feature where there is one). Elements more likely "no object" than not are masked out of
every attention. With s_uncer / d_uncer the branch's tokens go through the paper's fusion module
(their b with their vertices); with uncer_gate the gate, pooled over the uncertainty-aware tokens,
weighs the history the planner reads. An ego query (ego-status history) attends to the tokens (and
the temporal features, where the planner has them) and scores 3 commands x K modes x T waypoints
(6: 3 s), each the constant-velocity extrapolation of the ego status as measured (never gated)
plus an anchor plus a predicted offset.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..world.observe import N_HIST
from .baselines import constant_velocity
from .fusion import UncertaintyFusion, log_scale
from .gate import UncertaintyGate

MAP_CLASSES, AGENT_CLASSES = 4, 5
N_MAP_POINTS, N_BOX_VERTICES = 20, 5
STATUS_FEATURES = 8
STATUS_UNIT = torch.tensor([1, 1, 1, 1, 10.0, 10.0, 3.0, 3.0])  # ego status inputs / this: velocities, accelerations ~1
POSITION_UNIT, VELOCITY_UNIT = 10.0, 10.0                        # metres, m/s: token inputs ~1
PERCEPTION_SOURCES = ("learned", "ground_truth", "sensor")


def decoder(d: int, heads: int, layers: int) -> nn.TransformerDecoder:
    layer = nn.TransformerDecoderLayer(d, heads, 2 * d, dropout=0.0, batch_first=True)
    return nn.TransformerDecoder(layer, layers)


def mlp(n_in: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, d), nn.ReLU(), nn.Linear(d, d))


def one_hot_prob(cls: torch.Tensor, n_classes: int) -> torch.Tensor:
    """(B, N) class with -1 padding -> (B, N, n_classes + 1) probabilities, padding = "no object"."""
    return F.one_hot(torch.where(cls >= 0, cls.long(), n_classes), n_classes + 1).float()


def dataset_perception(batch: dict, source: str, with_scale: bool = False) -> dict:
    """The perception an instrument row sees, straight from the dataset: "ground_truth" (the true
    values of what the heads are trained to output) or "sensor" (the vertices as the sensor
    rendered them, velocities as the velocity sensor measured them, classes as they are); with
    with_scale also the world's true b of every vertex."""
    if source not in PERCEPTION_SOURCES[1:]:
        raise ValueError(f"source must be one of {PERCEPTION_SOURCES[1:]}, got {source!r}")
    noisy = source == "sensor"
    out = {"map_points": batch["map_noisy" if noisy else "map_points"], "map_prob": one_hot_prob(batch["map_class"], MAP_CLASSES),
           "agent_vertices": batch["agent_noisy" if noisy else "agent_vertices"],
           "agent_prob": one_hot_prob(batch["agent_class"], AGENT_CLASSES),
           "agent_velocity": batch["agent_velocity_measured" if noisy else "agent_velocity"]}
    if with_scale:
        out.update(map_b=batch["map_scale"], agent_b=batch["agent_scale"])
    return out


REDRAW_KEYS = ("map_points", "map_scale", "agent_vertices", "agent_scale", "agent_velocity")  # what a redraw reads


def redraw_sensor_noise(perception: dict, batch: dict, velocity_noise: float) -> dict:
    """perception (dataset_perception's, source "sensor") with the sensor's noise drawn anew from
    the batch's truth and true b: each vertex and axis Laplace(0, b), each velocity axis Laplace(0,
    velocity_noise x its centre's b), as the world draws them (sensor.draw_noise with
    noise_correlation 0, observe.observe); b itself stays as it was."""
    return perception | {"map_points": batch["map_points"] + laplace_noise(batch["map_scale"]),
                         "agent_vertices": batch["agent_vertices"] + laplace_noise(batch["agent_scale"]),
                         "agent_velocity": batch["agent_velocity"]
                         + laplace_noise(velocity_noise * batch["agent_scale"][..., -1, :])}


def jitter_scale(perception: dict, sigma: float) -> dict:
    """perception with every vertex's b times its own exp(N(0, sigma)) factor (b_jitter): the b a
    planner reads no longer repeats exactly from epoch to epoch (a probe of whether an exact b is
    what lets it learn its training scenes); padding (b = 0) stays 0."""
    return perception | {k: perception[k] * torch.exp(sigma * torch.randn_like(perception[k])) for k in ("map_b", "agent_b")}


def laplace_noise(scale: torch.Tensor) -> torch.Tensor:
    """Laplace(0, scale) draws from torch's global generator; scale 0 (a padding slot) draws 0,
    where torch.distributions.Laplace needs a scale > 0."""
    real = scale > 0
    return torch.where(real, torch.distributions.Laplace(0.0, torch.where(real, scale, 1.0)).sample(), 0.0)


class ScaleInput(nn.Module):
    """token_scale's way in for b (a probe, no fusion module): the log b of an element's vertices
    through a linear map, added to the first layer of the element's token MLP. The map starts at
    zero, so the planner starts as the one without b."""

    def __init__(self, n_vertices: int, d: int):
        super().__init__()
        self.linear = nn.Linear(n_vertices * 2, d, bias=False)
        nn.init.zeros_(self.linear.weight)

    def forward(self, token_mlp: nn.Sequential, x: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        first, activation, last = token_mlp
        return last(activation(first(x) + self.linear(log_scale(b).flatten(-2))))


class TokenPlanner(nn.Module):
    """What every perception-based planner shares: one token per map and agent element, fused
    with its b where the planner has the fusion module, and an always-attendable empty token."""

    def __init__(self, d: int, heads: int, fusion_branches: tuple[str, ...], fusion_options: dict | None,
                 token_scale: bool = False):
        """fusion_options: UncertaintyFusion's fusion_input, mode and residual (its defaults where absent);
        token_scale (a probe): each token's MLP also reads its vertices' log b (ScaleInput)."""
        super().__init__()
        self.map_token = mlp(N_MAP_POINTS * 2 + MAP_CLASSES + 1, d)
        self.agent_token = mlp(N_BOX_VERTICES * 2 + AGENT_CLASSES + 1 + 2, d)
        self.scale_input = (nn.ModuleDict({"map": ScaleInput(N_MAP_POINTS, d), "agent": ScaleInput(N_BOX_VERTICES, d)})
                            if token_scale else None)
        self.empty_token = nn.Parameter(torch.randn(1, 1, d) * 0.02)  # always attendable: no scene is empty
        self.fusion = UncertaintyFusion(d, fusion_branches, heads, **(fusion_options or {})) if fusion_branches else None

    def tokens(self, p: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(map tokens, map keep mask, agent tokens, agent keep mask), fused where the planner has fusion."""
        map_in = torch.cat([p["map_points"].flatten(-2) / POSITION_UNIT, p["map_prob"]], -1)
        agent_in = torch.cat([p["agent_vertices"].flatten(-2) / POSITION_UNIT, p["agent_prob"],
                              p["agent_velocity"] / VELOCITY_UNIT], -1)
        if self.scale_input is None:
            map_t, agent_t = self.map_token(map_in.detach()), self.agent_token(agent_in.detach())
        else:
            map_t = self.scale_input["map"](self.map_token, map_in.detach(), p["map_b"])
            agent_t = self.scale_input["agent"](self.agent_token, agent_in.detach(), p["agent_b"])
        if "map_query" in p:
            map_t, agent_t = map_t + p["map_query"], agent_t + p["agent_query"]
        map_keep, agent_keep = p["map_prob"][..., -1] < 0.5, p["agent_prob"][..., -1] < 0.5
        if self.fusion is not None:
            branches = {}
            if "map" in self.fusion.branches:
                branches["map"] = (map_t, p["map_points"], p["map_b"], map_keep)
            if "agent" in self.fusion.branches:
                k = p["agent_b"].shape[-2]  # 5 vertices, or the centre only
                branches["agent"] = (agent_t, p["agent_vertices"][..., -k:, :], p["agent_b"], agent_keep)
            fused = self.fusion.fuse(branches)
            map_t, agent_t = fused.get("map", map_t), fused.get("agent", agent_t)
        return map_t, map_keep, agent_t, agent_keep


class Planner(TokenPlanner):
    def __init__(self, anchors: torch.Tensor, d: int = 64, heads: int = 4, layers: int = 3,
                 fusion_branches: tuple[str, ...] = (), fusion_options: dict | None = None,
                 gate_target: str | None = None, gate_bias: float = 0.0, temporal: bool = True,
                 token_scale: bool = False):
        """anchors: (3 commands, K, T, 2) k-means of how training experts depart from constant
        velocity (train.planning_anchors; T waypoints at 2 Hz: the plans' horizon); fusion_branches: "map", "agent" (s_uncer, d_uncer);
        fusion_options: TokenPlanner's; gate_target: None (no gate), "temporal" or "ego"; temporal:
        the planner gets temporal features; token_scale: TokenPlanner's."""
        super().__init__(d, heads, fusion_branches, fusion_options, token_scale)
        self.gate = UncertaintyGate(d, N_HIST, gate_target, STATUS_FEATURES, gate_bias) if gate_target else None
        self.time_embedding = nn.Parameter(torch.randn(N_HIST, d) * 0.02) if temporal else None
        self.ego_query = nn.Parameter(torch.randn(1, d) * 0.02)
        self.ego_status = mlp(N_HIST * STATUS_FEATURES, d)
        self.decoder = decoder(d, heads, layers)
        self.register_buffer("anchors", anchors.float().clone())
        self.horizon = anchors.shape[-2]
        self.anchor_embedding = mlp(self.horizon * 2, d)
        self.mode_head = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, self.horizon * 2 + 1))

    def forward(self, perception: dict, ego_status: torch.Tensor, temporal: torch.Tensor | None = None) -> dict:
        """perception (module docstring), ego_status (B, 4, 8), temporal (B, N_tq, T, d) or None ->
        trajectories (B, 3, K, 6, 2), mode_logits (B, 3, K), gate, prior (B, 6, 2)."""
        map_t, map_keep, agent_t, agent_keep = self.tokens(perception)
        B = len(map_t)
        # the plan's frame of reference: the status as measured, so a gate on the history the
        # planner reads never bends the kinematics the plan is extrapolated from
        prior = constant_velocity(ego_status, self.horizon)              # (B, T, 2)
        gate = None
        if self.gate is not None:
            gate = self.gate(torch.cat([map_t, agent_t], 1), torch.cat([map_keep, agent_keep], 1))
            if self.gate.target == "temporal":
                temporal = UncertaintyGate.apply(gate, temporal)
            else:
                ego_status = UncertaintyGate.apply(gate, ego_status)
        memory = [agent_t, map_t, self.empty_token.expand(B, -1, -1)]
        keep = [agent_keep, map_keep, agent_keep.new_ones(B, 1)]
        if temporal is not None:
            temporal = (temporal + self.time_embedding[None, None]).flatten(1, 2)
            memory.append(temporal)
            keep.append(agent_keep.new_ones(temporal.shape[:2]))
        status = self.ego_status((ego_status / STATUS_UNIT).flatten(1))
        ego = self.decoder(self.ego_query.expand(B, -1, -1) + status[:, None], torch.cat(memory, 1),
                           memory_key_padding_mask=~torch.cat(keep, 1))[:, 0]
        # the status embedding also goes straight to the modes: kinematics should not have to
        # survive three normalised attention layers
        modes = (ego + status)[:, None, None] + self.anchor_embedding(self.anchors.flatten(-2) / POSITION_UNIT)[None]
        head = self.mode_head(modes)                                     # (B, 3, K, 13)
        trajectories = prior[:, None, None] + self.anchors[None] + head[..., :-1].unflatten(-1, (self.horizon, 2))
        return {"trajectories": trajectories, "mode_logits": head[..., -1], "gate": gate, "prior": prior}


class PlannerEnsemble(nn.Module):
    """Planners of the same design, each from its own initialisation, read the same inputs; the
    plan for a command is the mean of the members' plans (their highest-scoring modes). By the
    triangle inequality the mean plan is never farther from the expert than the members are on
    average, and it averages out the spread between initialisations that single runs show.
    Out: trajectories (B, 3, 1, 6, 2) (one mode: the mean plan), mode_logits zeros, gate (the
    members' mean, or None), prior, and "members" (each member's output, for the planning loss)."""

    def __init__(self, members: list[Planner]):
        super().__init__()
        self.members = nn.ModuleList(members)
        self.register_buffer("anchors", members[0].anchors.clone())

    def forward(self, perception: dict, ego_status: torch.Tensor, temporal: torch.Tensor | None = None) -> dict:
        outs = [m(perception, ego_status, temporal) for m in self.members]
        horizon = self.members[0].horizon
        best = [o["trajectories"].gather(2, o["mode_logits"].argmax(-1)[..., None, None, None]
                                         .expand(-1, -1, 1, horizon, 2)) for o in outs]   # (B, 3, 1, T, 2) each
        plans = torch.stack(best).mean(0)
        gates = [o["gate"] for o in outs]
        return {"trajectories": plans, "mode_logits": plans.new_zeros(plans.shape[:3]),
                "gate": None if gates[0] is None else torch.stack(gates).mean(0), "prior": outs[0]["prior"],
                "members": outs}
