"""mini SparseDrive with the three UniUncer modules, each behind its own flag.

    raster (current frame) -> BEV encoder -> 64 tokens (8 x 8), and a 16 x 16 grid of agent proposals
        -> map decoder   -> map queries   -> class + LaplaceHead (20 vertices)        [s_uncer: b, fusion]
        -> agent decoder -> agent queries -> class + LaplaceHead (box -> 4 corners + centre) [d_uncer: b, fusion]
    raster (t-3..t, dynamic channels) -> temporal encoder -> temporal features (16 tokens x 4 steps)
    uncertainty-aware queries -> gate [uncer_gate] -> gated temporal features (or ego-status history)
    ego query (ego-status history) attends to agent + map queries and temporal features
        -> 3 commands x K modes x 6 waypoints + mode scores, on a constant-velocity prior

The Laplace head is `laplace.LaplaceHead`, the fusion `fusion.UncertaintyFusion`, the gate
`gate.UncertaintyGate`; with all three flags off this is the deterministic baseline, otherwise
the same network.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .fusion import UncertaintyFusion
from .gate import UncertaintyGate
from .baselines import constant_velocity
from .laplace import LaplaceHead
from .matching import gather_matched, match
from .observe import N_FUT, N_HIST

MAP_CLASSES, AGENT_CLASSES = 3, 5
N_MAP_POINTS, N_BOX_VERTICES = 20, 5
STATUS_FEATURES = 8
CURRENT_CHANNELS = [0, 1, 2, 3, 7, 11]              # map channels + vehicles_t0 + vulnerable_t0
DYNAMIC_CHANNELS = [(4 + t, 8 + t) for t in range(N_HIST)]  # vehicles, vulnerable at t-3..t
BEV_CENTRE = torch.tensor([12.0, 0.0])              # metres; the BEV spans x in [-12, 36], y in [-24, 24]
BEV_HALF = torch.tensor([24.0, 24.0])
AGENT_OFFSET_UNIT = 3.0                             # metres: one cell of the 16 x 16 proposal grid
STATUS_UNIT = torch.tensor([1, 1, 1, 1, 10.0, 10.0, 3.0, 3.0])  # ego status inputs / this: velocities, accelerations ~1


@dataclass(frozen=True)
class ModelConfig:
    s_uncer: bool = False              # static Laplace head + fusion of map queries
    d_uncer: bool = False              # dynamic Laplace head + fusion of agent queries
    uncer_gate: bool = False           # uncertainty-aware gate on history
    gate_target: str = "temporal"      # "temporal": T weights on temporal features; "ego": L x T on ego status
    scale_activation: str = "softplus"  # "softplus" (+1e-6, paper) or "clamp" (official code)
    dynamic_vertices: str = "corners_centre"  # "corners_centre" (paper) or "centre" (official code)
    fusion_input: str = "vertices"     # "vertices": mu and b (paper); "scale": b only (official code)
    gate_bias: float = 0.0             # initial bias of the gate projection (official code: 1.0)
    uncertainty_source: str = "predicted"  # "predicted" b, or "oracle": the world's true scale of the matched element
    d_model: int = 64                  # width of every token
    heads: int = 4                     # attention heads
    decoder_layers: int = 3            # layers of the map and agent decoders
    planner_layers: int = 3            # layers of the planner's ego-query decoder
    map_queries: int = 24              # map element queries
    agent_queries: int = 20            # agent queries
    modes: int = 6                     # planning modes K per command


def box_vertices(box: torch.Tensor) -> torch.Tensor:
    """(..., 5) boxes (x, y, w, l, yaw) -> (..., 5, 2): 4 corners (FL, FR, RR, RL) + centre, as
    geometry.box_to_vertices, differentiable."""
    x, y, w, l, yaw = box.unbind(-1)
    c, s = torch.cos(yaw), torch.sin(yaw)
    along = box.new_tensor([0.5, 0.5, -0.5, -0.5]) * l[..., None]
    across = box.new_tensor([0.5, -0.5, -0.5, 0.5]) * w[..., None]
    cx = x[..., None] + c[..., None] * along - s[..., None] * across
    cy = y[..., None] + s[..., None] * along + c[..., None] * across
    corners = torch.stack([cx, cy], -1)
    return torch.cat([corners, torch.stack([x, y], -1)[..., None, :]], -2)


def _decoder(cfg: ModelConfig, layers: int) -> nn.TransformerDecoder:
    layer = nn.TransformerDecoderLayer(cfg.d_model, cfg.heads, 2 * cfg.d_model, dropout=0.0, batch_first=True)
    return nn.TransformerDecoder(layer, layers)


class BEVEncoder(nn.Module):
    """Strided CNN: (B, C, 64, 64) -> coarse tokens (B, grid^2, d) with learned positions, and the
    feature map one stride finer (B, widths[-1], 2 grid, 2 grid)."""

    def __init__(self, in_channels: int, d: int, widths: tuple, grid: int):
        super().__init__()
        layers, c = [], in_channels
        for w in widths:
            layers += [nn.Conv2d(c, w, 3, stride=2, padding=1), nn.ReLU()]
            c = w
        self.cnn = nn.Sequential(*layers)
        self.head = nn.Conv2d(c, d, 3, stride=2, padding=1)
        self.grid = grid
        self.position = nn.Parameter(torch.randn(grid * grid, d) * 0.02)

    def forward(self, x):
        fine = self.cnn(x)
        f = self.head(fine)
        if f.shape[-1] != self.grid:
            f = nn.functional.adaptive_avg_pool2d(f, self.grid)
        return f.flatten(2).transpose(1, 2) + self.position, fine


class AgentProposals(nn.Module):
    """Agent queries by selection (two-stage DETR, CenterNet-like): an objectness score per cell of
    the fine BEV grid; the top-scoring cells become the agent queries, each with the cell centre as
    its reference point. Converges far faster on a CPU budget than learned queries."""

    def __init__(self, channels: int, d: int, grid: int, queries: int):
        super().__init__()
        self.project = nn.Conv2d(channels, d, 1)
        self.objectness = nn.Conv2d(d, 1, 1)
        self.position = nn.Parameter(torch.randn(grid * grid, d) * 0.02)
        self.queries, self.grid = queries, grid
        cell = BEV_HALF * 2 / grid
        ix, iy = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")  # rows along x
        centres = torch.stack([ix, iy], -1).reshape(-1, 2).float() * cell + cell / 2 + BEV_CENTRE - BEV_HALF
        self.register_buffer("centres", centres)  # (grid^2, 2) metres

    def forward(self, fine):
        f = self.project(fine)
        logits = self.objectness(f).flatten(1)                                   # (B, grid^2)
        tokens = f.flatten(2).transpose(1, 2) + self.position
        top = logits.detach().topk(self.queries, dim=1).indices                  # (B, Q)
        queries = torch.gather(tokens, 1, top[..., None].expand(-1, -1, tokens.shape[-1]))
        return queries, self.centres[top], logits

    def heatmap_target(self, agent_box, agent_class):
        """(B, grid^2) 1 where a cell holds the centre of a true agent."""
        cell = BEV_HALF * 2 / self.grid
        ij = ((agent_box[..., :2] - (BEV_CENTRE - BEV_HALF)) / cell).floor().long().clamp(0, self.grid - 1)
        target = torch.zeros(len(agent_box), self.grid * self.grid)
        b, a = torch.nonzero(agent_class >= 0, as_tuple=True)
        target[b, ij[b, a, 0] * self.grid + ij[b, a, 1]] = 1.0
        return target


class MiniSparseDrive(nn.Module):
    def __init__(self, cfg: ModelConfig, anchors: torch.Tensor):
        """anchors: (3 commands, K, 6, 2) planning anchors: k-means of how training experts depart
        from constant velocity (train.planning_anchors). A mode's trajectory is the constant-velocity
        extrapolation of the ego status the planner sees, plus its anchor, plus a predicted offset."""
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.encoder = BEVEncoder(len(CURRENT_CHANNELS), d, (48, 96), grid=8)
        self.temporal_encoder = BEVEncoder(2, d, (16, 32), grid=4)
        self.time_embedding = nn.Parameter(torch.randn(N_HIST, d) * 0.02)
        # perception: queries -> decoders -> class and Laplace heads
        self.map_query = nn.Parameter(torch.randn(cfg.map_queries, d) * 0.02)
        self.agent_proposals = AgentProposals(96, d, 16, cfg.agent_queries)
        self.map_decoder = _decoder(cfg, cfg.decoder_layers)
        self.agent_decoder = _decoder(cfg, cfg.decoder_layers)
        self.map_class = nn.Linear(d, MAP_CLASSES + 1)
        self.agent_class = nn.Linear(d, AGENT_CLASSES + 1)
        self.agent_vertex_count = N_BOX_VERTICES if cfg.dynamic_vertices == "corners_centre" else 1
        self.map_head = LaplaceHead(d, N_MAP_POINTS * 2, N_MAP_POINTS, cfg.s_uncer, cfg.scale_activation, 5.0)
        self.agent_head = LaplaceHead(d, 6, self.agent_vertex_count, cfg.d_uncer, cfg.scale_activation, 10.0)
        # the UniUncer modules
        branches = tuple(name for name, on in (("map", cfg.s_uncer), ("agent", cfg.d_uncer)) if on)
        self.fusion = UncertaintyFusion(d, branches, cfg.heads, cfg.fusion_input) if branches else None
        self.gate = (UncertaintyGate(d, N_HIST, cfg.gate_target, STATUS_FEATURES, cfg.gate_bias)
                     if cfg.uncer_gate else None)
        # planner
        self.map_position = nn.Linear(N_MAP_POINTS * 2, d)
        self.agent_position = nn.Linear(N_BOX_VERTICES * 2, d)
        self.ego_query = nn.Parameter(torch.randn(1, d) * 0.02)
        self.ego_status = nn.Sequential(nn.Linear(N_HIST * STATUS_FEATURES, d), nn.ReLU(), nn.Linear(d, d))
        self.planner = _decoder(cfg, cfg.planner_layers)
        self.register_buffer("anchors", anchors.float().clone())
        self.anchor_embedding = nn.Sequential(nn.Linear(N_FUT * 2, d), nn.ReLU(), nn.Linear(d, d))
        self.mode_head = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, N_FUT * 2 + 1))

    # --- perception -----------------------------------------------------------------------------
    def _perceive(self, raster):
        tokens, fine = self.encoder(raster[:, CURRENT_CHANNELS])
        B = len(raster)
        map_q = self.map_decoder(self.map_query.expand(B, -1, -1), tokens)
        agent_q, reference, objectness = self.agent_proposals(fine)
        agent_q = self.agent_decoder(agent_q, tokens)
        map_loc, map_b = self.map_head(map_q)
        map_mu = map_loc.unflatten(-1, (N_MAP_POINTS, 2)) * BEV_HALF + BEV_CENTRE
        box_raw, agent_b = self.agent_head(agent_q)
        xy = reference + box_raw[..., :2] * AGENT_OFFSET_UNIT
        wl = torch.exp(box_raw[..., 2:4].clamp(-3, 3)) * box_raw.new_tensor([2.0, 4.5])
        yaw = torch.atan2(box_raw[..., 4], box_raw[..., 5])
        box = torch.cat([xy, wl, yaw[..., None]], -1)
        return {"map_query": map_q, "agent_query": agent_q, "map_logits": self.map_class(map_q),
                "agent_logits": self.agent_class(agent_q), "map_mu": map_mu, "map_b": map_b,
                "agent_box": box, "agent_box_raw": box_raw, "agent_vertices": box_vertices(box), "agent_b": agent_b,
                "objectness": objectness}

    def _temporal(self, raster):
        B = len(raster)
        frames = torch.stack([raster[:, list(ch)] for ch in DYNAMIC_CHANNELS], 1).flatten(0, 1)
        feats = self.temporal_encoder(frames)[0].unflatten(0, (B, N_HIST))  # (B, T, N_tq, d)
        return feats.transpose(1, 2)                                     # (B, N_tq, T, d)

    def _fuse(self, out, batch):
        """Uncertainty fusion; with uncertainty_source="oracle" the matched queries carry the world's
        true scale of their ground-truth element instead of the predicted b."""
        map_q, agent_q = out["map_query"], out["agent_query"]
        oracle = self.cfg.uncertainty_source == "oracle"
        if self.cfg.s_uncer:
            b = self._oracle_scale(out["map_b"], out["map_matches"], batch["map_scale"]) if oracle else out["map_b"]
            map_q = self.fusion("map", map_q, out["map_mu"], b)
        if self.cfg.d_uncer:
            k = self.agent_vertex_count
            mu = out["agent_vertices"][..., -k:, :]  # all 5 vertices, or the centre only
            b = (self._oracle_scale(out["agent_b"], out["agent_matches"], batch["agent_scale"][..., -k:, :])
                 if oracle else out["agent_b"])
            agent_q = self.fusion("agent", agent_q, mu, b)
        return map_q, agent_q

    @staticmethod
    def _oracle_scale(b, matches, true_scale):
        b_i, q_i, _, (scale,) = gather_matched(matches, true_scale)
        b = b.clone()
        b[b_i, q_i] = scale.to(b)
        return b

    # --- planning -------------------------------------------------------------------------------
    def _plan(self, out, map_q, agent_q, temporal, ego_status):
        B, d = len(map_q), self.cfg.d_model
        gate = None
        if self.gate is not None:
            gate = self.gate(torch.cat([map_q, agent_q], 1))
            if self.cfg.gate_target == "temporal":
                temporal = UncertaintyGate.apply(gate, temporal)
            else:
                ego_status = UncertaintyGate.apply(gate, ego_status)
        temporal = (temporal + self.time_embedding[None, None]).flatten(1, 2)
        map_tokens = map_q + self.map_position(out["map_mu"].detach().flatten(-2) / 10.0)
        agent_tokens = agent_q + self.agent_position(out["agent_vertices"].detach().flatten(-2) / 10.0)
        memory = torch.cat([agent_tokens, map_tokens, temporal], 1)
        status = self.ego_status((ego_status / STATUS_UNIT).flatten(1))
        ego = self.planner(self.ego_query.expand(B, -1, -1) + status[:, None], memory)[:, 0]  # (B, d)
        anchors = self.anchors                                           # (3, K, 6, 2)
        # the status embedding also goes straight to the modes: kinematics should not have to
        # survive three normalised attention layers
        modes = (ego + status)[:, None, None] + self.anchor_embedding(anchors.flatten(-2) / 10.0)[None]
        head = self.mode_head(modes)                                     # (B, 3, K, 13)
        prior = constant_velocity(ego_status)                            # (B, 6, 2), from the (gated) status
        trajectories = prior[:, None, None] + anchors[None] + head[..., :-1].unflatten(-1, (N_FUT, 2))
        return {"trajectories": trajectories, "mode_logits": head[..., -1], "gate": gate, "prior": prior}

    def forward(self, batch: dict) -> dict:
        """batch: raster (B, 12, H, W) in [0, 1], ego_status (B, 4, 8); with ground truth
        (map_class, map_points, agent_class, agent_vertices, *_scale) the predictions are also
        matched to it (for the losses, the metrics and oracle uncertainty)."""
        out = self._perceive(batch["raster"])
        if "map_class" in batch:
            out["map_matches"] = match(out["map_logits"], out["map_mu"], batch["map_class"], batch["map_points"], True)
            out["agent_matches"] = match(out["agent_logits"], out["agent_vertices"], batch["agent_class"],
                                         batch["agent_vertices"], False)
        elif self.cfg.uncertainty_source == "oracle":
            raise ValueError("oracle uncertainty needs the ground truth in the batch")
        map_q, agent_q = self._fuse(out, batch)
        out.update(self._plan(out, map_q, agent_q, self._temporal(batch["raster"]), batch["ego_status"]))
        return out

    @staticmethod
    def select_plan(out: dict, command: torch.Tensor) -> torch.Tensor:
        """(B, 6, 2): the highest-scoring mode among those of the given command."""
        i = torch.arange(len(command))
        traj, logits = out["trajectories"][i, command.long()], out["mode_logits"][i, command.long()]
        return traj[i, logits.argmax(-1)]
