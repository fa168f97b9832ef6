"""mini SparseDrive with the three UniUncer modules, each behind its own flag, and the instrument
planner that reads its perception straight from the dataset.

    raster (current frame + vehicles / vulnerable at t-1, t-2 + velocity channels) -> BEV encoder -> 64 tokens (8 x 8),
        and a 16 x 16 grid of agent proposals (at the default 0.75 m per pixel; a finer raster, a finer grid)
        -> map decoder   -> map queries   -> class + LaplaceHead (20 vertices)                  [s_uncer: b]
        -> agent decoder -> agent queries -> class + LaplaceHead (box -> 4 corners + centre)   [d_uncer: b]
                                             + velocity head (+ a patch at the predicted centre);
                                             each agent query + AgentPatch (its raster patch at t0,
                                             t-1, t-2) before the heads
        [ours: evidence.VertexEvidence, the raster around each predicted vertex: map_refine moves map
         vertices, scale_evidence="patch" adds to b]
    raster (t-3..t, dynamic channels) -> temporal encoder -> temporal features (16 tokens x 4 steps)
    perception (vertices, class probabilities, velocities, b, queries) -> planner.Planner:
        tokens -> fusion [s_uncer, d_uncer] -> gate [uncer_gate] -> ego query -> 3 commands x K modes

With planner_reads="decoded" the planner reads the decoded elements only (no decoder queries, no
temporal features): what an instrument row reads, from the model's own perception;
"decoded_temporal" adds the temporal features (what the paper's temporal gate weighs), still
without the decoder queries.

The Laplace head is `laplace.LaplaceHead`, the fusion `fusion.UncertaintyFusion`, the gate
`gate.UncertaintyGate`, the planner `planner.Planner`; with all three flags off this is the
deterministic baseline, otherwise the same network. Both planners here answer the common
interface of `interface`, as the baselines do.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from ..world.config import WorldConfig
from ..world.observe import N_HIST
from .diffusion import DiffusionPlanner
from .evidence import (AGENT_EVIDENCE_CHANNELS, BEV_CENTRE, BEV_HALF, MAP_EVIDENCE_CHANNELS, MOTION_CHANNELS,
                       AgentPatch, VertexEvidence, velocity_readout)
from .interface import BATCH_KEYS, PLANNING_KEYS, select_plan
from .laplace import LaplaceHead
from .losses import CLEARANCE_KEYS, losses, planning_terms
from .matching import gather_matched, match
from .planner import (AGENT_CLASSES, MAP_CLASSES, N_BOX_VERTICES, N_MAP_POINTS, VELOCITY_UNIT, Planner,
                      PlannerEnsemble, REDRAW_KEYS, dataset_perception, decoder, jitter_scale,
                      redraw_sensor_noise)

CURRENT_CHANNELS = MAP_EVIDENCE_CHANNELS + MOTION_CHANNELS  # map; vehicles + vulnerable at t0, t-1, t-2; velocity
DYNAMIC_CHANNELS = [(4 + t, 8 + t) for t in range(N_HIST)]  # vehicles, vulnerable at t-3..t
REFINE_UNIT = 0.75                                  # metres (a pixel): map_refine's offsets are in this unit
AGENT_OFFSET_UNIT = 3.0                             # metres: one cell of the 16 x 16 proposal grid (0.75 m per pixel)
PLANNER_READS = ("all", "decoded", "decoded_temporal")  # what the planner of the learned model reads (ModelConfig)


@dataclass(frozen=True)
class ModelConfig:
    s_uncer: bool = False              # static Laplace head + fusion of map queries
    d_uncer: bool = False              # dynamic Laplace head + fusion of agent queries
    uncer_gate: bool = False           # uncertainty-aware gate on history
    gate_target: str = "temporal"      # "temporal": T weights on temporal features; "ego": L x T on ego status
    scale_activation: str = "softplus"  # "softplus" (+1e-6, paper) or "clamp" (official code)
    scale_evidence: str = "query"      # b from the query (paper), or "patch": + the raster around each vertex (ours)
    map_refine: bool = False           # each map vertex moved by what the raster around it shows (ours)
    b_target: str = "truth"            # what b is fitted to: the head's error against the ground truth (paper), or
                                       # "sensor": the sensor's own error at each vertex (ours; losses._vertex_term)
    dynamic_vertices: str = "corners_centre"  # "corners_centre" (paper) or "centre" (official code)
    fusion_input: str = "vertices"     # "vertices": mu and b (paper); "scale": b only (official code)
    fusion_mode: str = "attention"     # "attention" over the branch (paper); "concat": [query, own feature] -> MLP (code); "film" (ours)
    fusion_residual: str = "norm"      # "norm": LayerNorm(Q + fused) (mmcv); "zero_init": Q + fused, starting at Q (ours)
    gate_bias: float = 0.0             # initial bias of the gate projection (official code: 1.0)
    uncertainty_source: str = "predicted"  # "predicted" b, or "oracle": the world's true scale of the matched element;
                                           # instrument rows: "predicted" is the true b, "constant" CONTROL_SCALE
    token_scale: bool = False          # instrument probe: b enters each token's MLP beside its vertices, no fusion module
    plan_clearance: float = 0.0        # weight of the planning loss's clearance term (losses.clearance_shortfall; 0: none)
    mode_score: str = "anchor"         # the mode the classification scores highest (losses.MODE_SCORES)
    fresh_noise: bool = False          # instrument "sensor" rows: training draws the sensor's noise afresh (planner.redraw_sensor_noise)
    velocity_noise: float = WorldConfig.velocity_noise  # the world's (RunConfig.model_config copies it): the velocity noise fresh_noise draws
    resolution: float = WorldConfig.resolution  # the world's too: metres per raster pixel, for the proposal grid and the patch readers
    b_jitter: float = 0.0              # instrument rows with b: training reads b x exp(N(0, b_jitter)) per vertex (planner.jitter_scale)
    d_model: int = 64                  # width of every token
    heads: int = 4                     # attention heads
    decoder_layers: int = 3            # layers of the map and agent decoders
    planner_layers: int = 3            # layers of the planner's ego-query decoder
    perception: str = "learned"        # "learned" (BEV decoders), or instruments: "ground_truth", "sensor" (dataset)
    planner_reads: str = "all"         # learned perception: "all" (decoded elements + decoder queries + temporal
                                       # features), "decoded" (the decoded elements only, as an instrument row
                                       # reads) or "decoded_temporal" (those + the temporal features)
    map_queries: int = 24              # map element queries
    agent_queries: int = 20            # agent queries
    modes: int = 6                     # planning modes K per command
    planner_ensemble: int = 1          # planners from their own initialisations; >1: the plan is their mean
    planner: str = "sparsedrive"       # "sparsedrive" (planner.Planner) or "diffusiondrive" (diffusion.DiffusionPlanner)
    diffusion_status: str = "current"  # DiffusionPlanner's ego status: "current" frame (DiffusionDrive) or 4-frame "history"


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


def map_vertices(map_loc: torch.Tensor) -> torch.Tensor:
    """(..., 40) map head locations in BEV units -> (..., 20, 2) vertices (m)."""
    return map_loc.unflatten(-1, (N_MAP_POINTS, 2)) * BEV_HALF + BEV_CENTRE


def agent_box(reference: torch.Tensor, box_raw: torch.Tensor) -> torch.Tensor:
    """(..., 2) reference cell centres (m), (..., 6) agent head locations -> (..., 5) boxes (x, y, w, l, yaw)."""
    xy = reference + box_raw[..., :2] * AGENT_OFFSET_UNIT
    wl = torch.exp(box_raw[..., 2:4].clamp(-3, 3)) * box_raw.new_tensor([2.0, 4.5])
    yaw = torch.atan2(box_raw[..., 4], box_raw[..., 5])
    return torch.cat([xy, wl, yaw[..., None]], -1)


def make_planner(cfg: ModelConfig, anchors: torch.Tensor, temporal: bool, bev: bool = False) -> nn.Module:
    """The planner cfg names; temporal: it reads temporal features (Planner); bev: it samples the
    BEV features (DiffusionPlanner)."""
    branches = tuple(name for name, on in (("map", cfg.s_uncer), ("agent", cfg.d_uncer)) if on)
    fusion = dict(fusion_input=cfg.fusion_input, mode=cfg.fusion_mode, residual=cfg.fusion_residual)
    if cfg.planner == "diffusiondrive":
        return DiffusionPlanner(anchors, cfg.d_model, cfg.heads, fusion_branches=branches, fusion_options=fusion,
                                gate=cfg.uncer_gate, gate_bias=cfg.gate_bias,
                                status_history=cfg.diffusion_status == "history",
                                bev_geometry=(BEV_CENTRE, BEV_HALF) if bev else None)
    members = [Planner(anchors, cfg.d_model, cfg.heads, cfg.planner_layers, branches, fusion,
                       cfg.gate_target if cfg.uncer_gate else None, cfg.gate_bias, temporal, cfg.token_scale)
               for _ in range(cfg.planner_ensemble)]
    return members[0] if len(members) == 1 else PlannerEnsemble(members)


def proposal_grid(resolution: float) -> int:
    """Cells per side of the agent proposal grid: the BEV encoder's fine map, two stride-2 layers
    below the raster (16 at the default 0.75 m per pixel, 64 pixels)."""
    side = WorldConfig(resolution=resolution).grid_shape[0]
    return math.ceil(math.ceil(side / 2) / 2)


class BEVEncoder(nn.Module):
    """Strided CNN: (B, C, H, W) -> coarse tokens (B, grid^2, d) with learned positions, and the
    feature map one stride finer (B, widths[-1], 2 grid, 2 grid); `refine` 3 x 3 layers at that
    stride widen what a fine cell sees (an agent's motion over the stacked frames)."""

    def __init__(self, in_channels: int, d: int, widths: tuple, grid: int, refine: int = 0):
        super().__init__()
        layers, c = [], in_channels
        for w in widths:
            layers += [nn.Conv2d(c, w, 3, stride=2, padding=1), nn.ReLU()]
            c = w
        for _ in range(refine):
            layers += [nn.Conv2d(c, c, 3, padding=1), nn.ReLU()]
        self.cnn = nn.Sequential(*layers)
        self.head = nn.Conv2d(c, d, 3, stride=2, padding=1)
        self.grid = grid
        self.position = nn.Parameter(torch.randn(grid * grid, d) * 0.02)

    def forward(self, x):
        # the raster in its weights' layout: channels-last in MiniSparseDrive, so oneDNN runs NHWC throughout
        channels_last = self.head.weight.is_contiguous(memory_format=torch.channels_last)
        fine = self.cnn(x.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format))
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


class PlanningModel(nn.Module):
    """What MiniSparseDrive and InstrumentPlanner share: a `planner` (planner.Planner) fed by
    planner_inputs(batch); the planning loss on its anchors. Without perception heads the
    planning loss is the whole loss."""
    perceives = False  # has perception heads (evaluate scores them)
    batch_keys = BATCH_KEYS

    @property
    def anchors(self) -> torch.Tensor:
        return self.planner.anchors

    def forward(self, batch: dict) -> dict:
        inputs = self.planner_inputs(batch)
        if self.training:
            inputs = self.training_inputs(inputs, batch)
        return {**self.planner(**inputs), "planner_inputs": inputs}

    def training_inputs(self, inputs: dict, batch: dict) -> dict:
        """What the planner reads in a training step, from planner_inputs(batch) (or their cache):
        the same, but for an instrument row with fresh_noise, whose sensor draws its noise anew, or
        with b_jitter, whose b is jittered."""
        return inputs

    select_plan = staticmethod(select_plan)

    def planning_loss(self, out: dict, batch: dict) -> dict:
        return planning_terms(self.anchors, out, batch, self.cfg.plan_clearance, self.cfg.mode_score)

    @property
    def planning_keys(self) -> tuple[str, ...]:
        needs_agents = self.cfg.plan_clearance or self.cfg.mode_score == "safe_plan"
        return (PLANNING_KEYS + (CLEARANCE_KEYS if needs_agents else ())
                + (REDRAW_KEYS if self.cfg.fresh_noise else ()))

    def loss_terms(self, out: dict, batch: dict) -> dict:
        return self.planning_loss(out, batch)


class MiniSparseDrive(PlanningModel):
    perceives = True

    def __init__(self, cfg: ModelConfig, anchors: torch.Tensor):
        """anchors: (3 commands, K, 6, 2) planning anchors (planner.Planner)."""
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.encoder = BEVEncoder(len(CURRENT_CHANNELS), d, (48, 96), grid=8, refine=1)
        reads_temporal = cfg.planner_reads in ("all", "decoded_temporal")
        self.reads_bev = cfg.planner == "diffusiondrive"   # DiffusionDrive samples the BEV, it has no temporal features
        self.temporal_encoder = BEVEncoder(2, d, (16, 32), grid=4) if reads_temporal and not self.reads_bev else None
        # perception: queries -> decoders -> class and Laplace heads
        self.map_query = nn.Parameter(torch.randn(cfg.map_queries, d) * 0.02)
        self.agent_proposals = AgentProposals(96, d, proposal_grid(cfg.resolution), cfg.agent_queries)
        self.map_decoder = decoder(d, cfg.heads, cfg.decoder_layers)
        self.agent_decoder = decoder(d, cfg.heads, cfg.decoder_layers)
        self.map_class = nn.Linear(d, MAP_CLASSES + 1)
        self.agent_class = nn.Linear(d, AGENT_CLASSES + 1)
        self.agent_vertex_count = N_BOX_VERTICES if cfg.dynamic_vertices == "corners_centre" else 1
        self.map_head = LaplaceHead(d, N_MAP_POINTS * 2, N_MAP_POINTS, cfg.s_uncer, cfg.scale_activation, 5.0)
        self.agent_head = LaplaceHead(d, 6, self.agent_vertex_count, cfg.d_uncer, cfg.scale_activation, 10.0)
        # the raster around each predicted vertex (evidence.VertexEvidence): where a map vertex lies
        # (map_refine: a position offset) and how noisy a vertex is (scale_evidence="patch": a raw b offset)
        b_patch = cfg.scale_evidence == "patch"
        map_reads = (2 if cfg.map_refine else 0) + (2 if b_patch and cfg.s_uncer else 0)
        res = cfg.resolution
        self.map_evidence = VertexEvidence(MAP_EVIDENCE_CHANNELS, map_reads, resolution=res) if map_reads else None
        self.agent_evidence = VertexEvidence(AGENT_EVIDENCE_CHANNELS, resolution=res) if b_patch and cfg.d_uncer else None
        self.agent_patch = AgentPatch(d, res)       # around the query's cell, added to the query: box, class, b
        self.motion_patch = AgentPatch(d, res)      # around the predicted centre, where displacement is easiest to read
        # velocity = correction + trust * readout: (vx, vy) correction and a trust logit, which starts
        # near 1 so the head begins from what the velocity sensor says where the centre finds a reading
        self.agent_velocity = nn.Sequential(nn.Linear(2 * d + 3, d), nn.ReLU(), nn.Linear(d, 3))
        nn.init.constant_(self.agent_velocity[-1].bias, 0.0)
        nn.init.constant_(self.agent_velocity[-1].bias[2:], 2.0)
        self.planner = make_planner(cfg, anchors, temporal=self.temporal_encoder is not None, bev=self.reads_bev)
        # convolution weights channels-last (NHWC): oneDNN's kernels run them faster on a CPU, a training
        # step about a tenth (results/reference/probes/channels_last.py); the other parameters are not 4-D
        self.to(memory_format=torch.channels_last)

    # --- perception -----------------------------------------------------------------------------
    def _perceive(self, raster):
        tokens, fine = self.encoder(raster[:, CURRENT_CHANNELS])
        B = len(raster)
        map_q = self.map_decoder(self.map_query.expand(B, -1, -1), tokens)
        agent_q, reference, objectness = self.agent_proposals(fine)
        agent_q = self.agent_decoder(agent_q, tokens) + self.agent_patch(raster, reference)
        map_loc, map_raw_b = self.map_head.raw(map_q)
        map_mu = map_vertices(map_loc)
        if self.map_evidence is not None:  # move each vertex to where its evidence lies, and/or read its b there
            read = self.map_evidence(raster, map_mu)
            if self.cfg.map_refine:
                map_mu, read = map_mu + read[..., :2] * REFINE_UNIT, read[..., 2:]
            if read.shape[-1]:
                map_raw_b = map_raw_b + read
        box_raw, agent_raw_b = self.agent_head.raw(agent_q)
        box = agent_box(reference, box_raw)
        agent_vertices = box_vertices(box)
        if self.agent_evidence is not None:  # only with d_uncer, so there is a raw b to add to
            agent_raw_b = agent_raw_b + self.agent_evidence(raster, agent_vertices[..., -self.agent_vertex_count:, :])
        map_b = None if map_raw_b is None else self.map_head.scale(map_raw_b)
        agent_b = None if agent_raw_b is None else self.agent_head.scale(agent_raw_b)
        xy = box[..., :2]
        motion = self.motion_patch.patches(raster, xy)
        readout = velocity_readout(raster, xy)
        seen = self.motion_patch.cnn(motion).unflatten(0, xy.shape[:2])
        head = self.agent_velocity(torch.cat([seen, readout, agent_q], -1))
        velocity = (head[..., :2] + torch.sigmoid(head[..., 2:]) * readout[..., :2]) * VELOCITY_UNIT
        return {"map_query": map_q, "agent_query": agent_q, "map_logits": self.map_class(map_q),
                "agent_logits": self.agent_class(agent_q), "map_mu": map_mu, "map_b": map_b,
                "agent_box": box, "agent_box_raw": box_raw, "agent_vertices": agent_vertices, "agent_b": agent_b,
                "agent_velocity": velocity, "objectness": objectness,
                "bev": tokens.transpose(1, 2).unflatten(-1, (self.encoder.grid, self.encoder.grid))}  # (B, d, 8, 8)

    def _temporal(self, raster):
        B = len(raster)
        frames = torch.stack([raster[:, list(ch)] for ch in DYNAMIC_CHANNELS], 1).flatten(0, 1)
        feats = self.temporal_encoder(frames)[0].unflatten(0, (B, N_HIST))  # (B, T, N_tq, d)
        return feats.transpose(1, 2)                                     # (B, N_tq, T, d)

    def perception(self, out: dict, batch: dict) -> dict:
        """What the planner reads (planner module docstring); with uncertainty_source="oracle" the
        matched elements carry the world's true scale of their ground-truth element, not the predicted b."""
        p = {"map_points": out["map_mu"], "map_prob": out["map_logits"].softmax(-1).detach(),
             "agent_vertices": out["agent_vertices"], "agent_prob": out["agent_logits"].softmax(-1).detach(),
             "agent_velocity": out["agent_velocity"]}
        if self.cfg.planner_reads == "all":
            p.update(map_query=out["map_query"], agent_query=out["agent_query"])
        oracle = self.cfg.uncertainty_source == "oracle"
        if self.cfg.s_uncer:
            p["map_b"] = self._oracle_scale(out["map_b"], out["map_matches"], batch["map_scale"]) if oracle else out["map_b"]
        if self.cfg.d_uncer:
            k = self.agent_vertex_count
            p["agent_b"] = (self._oracle_scale(out["agent_b"], out["agent_matches"], batch["agent_scale"][..., -k:, :])
                            if oracle else out["agent_b"])
        return p

    @staticmethod
    def _oracle_scale(b, matches, true_scale):
        b_i, q_i, _, (scale,) = gather_matched(matches, true_scale)
        b = b.clone()
        b[b_i, q_i] = scale.to(b)
        return b

    def planner_inputs(self, batch: dict, out: dict | None = None) -> dict:
        """The planner's keyword inputs; out: the batch's perception outputs, perceived here (and
        matched only where oracle uncertainty needs it) when not given."""
        if out is None:
            out = self._perceive(batch["raster"])
            if self.cfg.uncertainty_source == "oracle":
                self._match(out, batch)
        inputs = {"perception": self.perception(out, batch), "ego_status": batch["ego_status"]}
        if self.reads_bev:
            return inputs | {"bev": out["bev"]}
        return inputs | {"temporal": self._temporal(batch["raster"]) if self.temporal_encoder is not None else None}

    def _match(self, out: dict, batch: dict):
        if "map_class" not in batch:
            raise ValueError("matching (losses, metrics, oracle uncertainty) needs the ground truth in the batch")
        out["map_matches"] = match(out["map_logits"], out["map_mu"], batch["map_class"], batch["map_points"], True)
        out["agent_matches"] = match(out["agent_logits"], out["agent_vertices"], batch["agent_class"],
                                     batch["agent_vertices"], False)

    def forward(self, batch: dict) -> dict:
        """batch: raster (B, 14, H, W) in [0, 1], ego_status (B, 4, 8); with ground truth
        (map_class, map_points, agent_class, agent_vertices, *_scale) the predictions are also
        matched to it (for the losses, the metrics and oracle uncertainty)."""
        out = self._perceive(batch["raster"])
        if "map_class" in batch or self.cfg.uncertainty_source == "oracle":
            self._match(out, batch)
        inputs = self.planner_inputs(batch, out)
        out.update(self.planner(**inputs), planner_inputs=inputs)
        return out

    def loss_terms(self, out: dict, batch: dict) -> dict:
        return losses(self, out, batch)


CONTROL_SCALE = 0.3  # metres: about the median true b of map and agent vertices in stage1 (0.29 and 0.30)


class InstrumentPlanner(PlanningModel):
    """The model's own planner fed perception made straight from the dataset (an instrument row):
    cfg.perception "ground_truth" or "sensor"; with s_uncer / d_uncer the fusion gets the world's
    true b of every vertex (with uncertainty_source="constant" the same CONTROL_SCALE for every
    vertex instead: what the fusion module does with no information in b). No raster, no
    perception training."""
    batch_keys = tuple(k for k in BATCH_KEYS if k != "raster")

    def __init__(self, cfg: ModelConfig, anchors: torch.Tensor):
        super().__init__()
        self.cfg = cfg
        self.planner = make_planner(cfg, anchors, temporal=False)

    def planner_inputs(self, batch: dict) -> dict:
        perception = dataset_perception(batch, self.cfg.perception, self.cfg.s_uncer or self.cfg.d_uncer or self.cfg.token_scale)
        if self.cfg.uncertainty_source == "constant":  # the fusion module as it is, with nothing to learn from b
            perception.update({k: torch.full_like(perception[k], CONTROL_SCALE) for k in ("map_b", "agent_b")})
        return {"perception": perception, "ego_status": batch["ego_status"]}

    def training_inputs(self, inputs: dict, batch: dict) -> dict:
        perception = inputs["perception"]
        if self.cfg.fresh_noise:
            perception = redraw_sensor_noise(perception, batch, self.cfg.velocity_noise)
        if self.cfg.b_jitter:
            perception = jitter_scale(perception, self.cfg.b_jitter)
        return inputs | {"perception": perception}
