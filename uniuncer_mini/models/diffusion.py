"""mini DiffusionDrive: a planner that denoises K trajectory anchors (truncated diffusion,
REFERENCE.md section 8), on the same perception tokens as planner.Planner.

    anchors (K, T, 2): k-means of how all training experts depart from constant-velocity
               extrapolation of the ego status (train.trajectory_anchors); the diffusion runs on
               that departure, in metres / SCALE, and every trajectory is the kinematic prior plus it
    training:  t ~ U{0..TRUNCATION-1}; x_t = sqrt(abar_t) anchor + sqrt(1 - abar_t) eps, clamped;
               the cascade predicts the clean trajectory x0 of every anchor (and a score)
    inference: the anchors noised once at INFERENCE_NOISE, then one DDIM step (eta 0) from each of
               ROLL_TIMESTEPS to the step before it; the plan is the last prediction's best anchor

Each cascade layer (CascadeLayer) samples the BEV features at its input waypoints (where the
model has a BEV), cross-attends to the agent and map tokens, then to the ego query, applies an
FFN and a FiLM modulation by the timestep, and predicts per anchor a score and offsets added to
its input waypoints; layer 2 refines layer 1's (detached) output. With gate_target="ego" the
paper's gate, pooled over the uncertainty-aware agent tokens, weighs the 4-frame ego status the
ego query reads (the kinematic prior is extrapolated from the status as measured).

Out: trajectories (B, 3, K, T, 2) and mode_logits (B, 3, K) (the same for every command: the
command reaches the planner through the ego status, as in DiffusionDrive), "layers" (each layer's
trajectories and mode_logits, all supervised), gate, prior (B, T, 2) (the kinematic prior).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..world.observe import N_HIST
from .baselines import constant_velocity
from .gate import UncertaintyGate
from .planner import STATUS_FEATURES, STATUS_UNIT, TokenPlanner, mlp

ANCHORS = 20                  # trajectory anchors (DiffusionDrive: 20)
TRAIN_STEPS = 1000            # DDIM schedule length, "scaled_linear" betas from 1e-4 to 0.02
TRUNCATION = 50               # training draws t in 0..49
INFERENCE_NOISE = 8           # the anchors are noised once at t = 8 ...
ROLL_TIMESTEPS = (10, 0)      # ... then denoised from t = 10 and t = 0, each a step to t - 1 (the official code)
# metres per unit of the diffused coordinates: half of DiffusionDrive's odometry range (x over
# [-1.2, 55.7] m, y over [-20, 26] m), so its noise is as many metres as DiffusionDrive's
SCALE = torch.tensor([(55.7 + 1.2) / 2, (26.0 + 20.0) / 2])
FREQUENCIES = 8               # sinusoidal features per waypoint coordinate


def alphas_cumprod() -> torch.Tensor:
    """(TRAIN_STEPS,) float64 cumulative products of 1 - beta, betas "scaled_linear" (diffusers)."""
    betas = torch.linspace(1e-4 ** 0.5, 0.02 ** 0.5, TRAIN_STEPS, dtype=torch.float64) ** 2
    return torch.cumprod(1.0 - betas, 0)


def normalise(xy: torch.Tensor) -> torch.Tensor:
    return xy / SCALE.to(xy)


def denormalise(z: torch.Tensor) -> torch.Tensor:
    return z * SCALE.to(z)


def add_noise(x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor, abar: torch.Tensor) -> torch.Tensor:
    """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; t (B,) per sample, x0 / noise (B, ...)."""
    a = abar[t].to(x0.dtype).reshape(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1.0 - a).sqrt() * noise


def ddim_step(x0: torch.Tensor, t: int, sample: torch.Tensor, abar: torch.Tensor) -> torch.Tensor:
    """The deterministic DDIM step (eta 0) from t to t - 1 given the predicted clean x0; at t = 0
    the step returns x0 itself (abar before step 0 is 1)."""
    a_t = abar[t].to(x0.dtype)
    a_prev = abar[t - 1].to(x0.dtype) if t > 0 else x0.new_tensor(1.0)
    eps = (sample - a_t.sqrt() * x0) / (1.0 - a_t).sqrt()
    return a_prev.sqrt() * x0 + (1.0 - a_prev).sqrt() * eps


def sinusoidal(x: torch.Tensor, n: int) -> torch.Tensor:
    """(..., ) -> (..., 2 n) sin / cos features at frequencies pi 2^0 .. pi 2^(n-1)."""
    f = math.pi * 2.0 ** torch.arange(n, dtype=x.dtype, device=x.device)
    return torch.cat([torch.sin(x[..., None] * f), torch.cos(x[..., None] * f)], -1)


def timestep_features(t: torch.Tensor, d: int) -> torch.Tensor:
    """(B,) integer timesteps -> (B, d) transformer-style sinusoidal embedding."""
    half = d // 2
    f = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    angle = t.float()[:, None] * f
    return torch.cat([torch.sin(angle), torch.cos(angle)], -1)


class CascadeLayer(nn.Module):
    def __init__(self, d: int, heads: int, horizon: int, bev: bool):
        super().__init__()
        self.horizon = horizon
        self.bev_weights = nn.Linear(d, horizon) if bev else None   # softmax over the waypoints
        self.bev_project = nn.Linear(d, d) if bev else None
        self.context = nn.MultiheadAttention(d, heads, batch_first=True)  # agent and map tokens
        self.ego = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, d))
        self.norms = nn.ModuleList(nn.LayerNorm(d) for _ in range(4))
        self.film = nn.Linear(d, 2 * d)
        self.score = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 1))
        self.offset = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, horizon * 2))

    def sample_bev(self, query, waypoints, bev, bev_centre, bev_half):
        """BEV features (B, d, H, W) bilinearly sampled at each anchor's waypoints, softmax-weighted
        over the waypoints by the query -> (B, K, d); zero off the BEV."""
        grid = ((waypoints - bev_centre.to(waypoints)) / bev_half.to(waypoints)).flip(-1)  # (column = y, row = x)
        sampled = F.grid_sample(bev, grid, align_corners=False)           # (B, d, K, T)
        weights = self.bev_weights(query).softmax(-1)                     # (B, K, T)
        return self.bev_project(torch.einsum("bdkt,bkt->bkd", sampled, weights))

    def forward(self, query, waypoints, memory, keep, ego, time, bev=None, bev_geometry=None):
        if self.bev_weights is not None:
            query = self.norms[0](query + self.sample_bev(query, waypoints, bev, *bev_geometry))
        query = self.norms[1](query + self.context(query, memory, memory, key_padding_mask=~keep, need_weights=False)[0])
        query = self.norms[2](query + self.ego(query, ego, ego, need_weights=False)[0])
        query = self.norms[3](query + self.ffn(query))
        scale, shift = self.film(time)[:, None].chunk(2, -1)
        query = query * (1.0 + scale) + shift
        offsets = self.offset(query).unflatten(-1, (self.horizon, 2))
        return query, waypoints + offsets, self.score(query)[..., 0]


class DiffusionPlanner(TokenPlanner):
    def __init__(self, anchors: torch.Tensor, d: int = 64, heads: int = 4, layers: int = 2,
                 fusion_branches: tuple[str, ...] = (), fusion_options: dict | None = None, gate: bool = False,
                 gate_bias: float = 0.0, status_history: bool = False, bev_geometry: tuple | None = None):
        """anchors (3, K, T, 2), the same K for every command (train.trajectory_anchors); gate: the
        ego-status gate (needs status_history); status_history: the ego query reads the 4-frame
        status (else the current frame only, as DiffusionDrive); bev_geometry: (centre, half
        extent) in metres of the BEV features the planner samples (None: no BEV, instrument rows)."""
        super().__init__(d, heads, fusion_branches, fusion_options)
        if gate and not status_history:
            raise ValueError("the ego-status gate weighs the 4-frame history: it needs status_history")
        self.register_buffer("anchors", anchors.float().clone())
        self.register_buffer("abar", alphas_cumprod())
        # one fixed draw, the same for every scene, so a scene's plan does not depend on its batch
        noise = torch.randn(anchors.shape[1:], generator=torch.Generator().manual_seed(0))
        self.register_buffer("inference_noise", noise, persistent=False)
        self.horizon = anchors.shape[-2]
        self.gate = UncertaintyGate(d, N_HIST, "ego", STATUS_FEATURES, gate_bias) if gate else None
        self.status_history = status_history
        self.ego_status = mlp((N_HIST if status_history else 1) * STATUS_FEATURES, d)
        self.trajectory_embedding = mlp(self.horizon * 2 * 2 * FREQUENCIES, d)
        self.time_embedding = mlp(d, d)
        self.layers = nn.ModuleList(CascadeLayer(d, heads, self.horizon, bev_geometry is not None) for _ in range(layers))
        self.bev_geometry = bev_geometry

    def cascade(self, sample, t, prior, memory, keep, ego, bev):
        """Every layer on the anchors' current (noisy) sample (B, K, T, 2, diffused units) at
        timestep t (B,) -> [(waypoints (B, K, T, 2) m, scores (B, K))] per layer."""
        sample = sample.clamp(-1, 1)
        waypoints = prior[:, None] + denormalise(sample)
        query = self.trajectory_embedding(sinusoidal(sample, FREQUENCIES).flatten(-3))
        time = self.time_embedding(timestep_features(t, query.shape[-1]))
        outs = []
        for layer in self.layers:
            query, waypoints, scores = layer(query, waypoints, memory, keep, ego, time, bev, self.bev_geometry)
            outs.append((waypoints, scores))
            waypoints = waypoints.detach()
        return outs

    def forward(self, perception: dict, ego_status: torch.Tensor, bev: torch.Tensor | None = None) -> dict:
        """perception (planner module docstring), ego_status (B, 4, 8), bev (B, d, H, W) or None."""
        map_t, map_keep, agent_t, agent_keep = self.tokens(perception)
        B = len(agent_t)
        prior = constant_velocity(ego_status, self.horizon)              # (B, T, 2), from the status as measured
        gate = None
        if self.gate is not None:
            gate = self.gate(agent_t, agent_keep)
            ego_status = UncertaintyGate.apply(gate, ego_status)             # what the ego query reads
        status = ego_status if self.status_history else ego_status[:, -1:]
        ego = self.ego_status((status / STATUS_UNIT).flatten(1))[:, None]
        memory = torch.cat([agent_t, map_t, self.empty_token.expand(B, -1, -1)], 1)
        keep = torch.cat([agent_keep, map_keep, agent_keep.new_ones(B, 1)], 1)
        x0 = normalise(self.anchors[0]).expand(B, -1, -1, -1)          # one anchor set for every command
        if self.training:
            t = torch.randint(0, TRUNCATION, (B,), device=x0.device)
            layers = self.cascade(add_noise(x0, torch.randn_like(x0), t, self.abar), t, prior, memory, keep, ego, bev)
        else:
            sample = add_noise(x0, self.inference_noise.expand_as(x0), torch.full((B,), INFERENCE_NOISE, device=x0.device), self.abar)
            for k in ROLL_TIMESTEPS:
                layers = self.cascade(sample, torch.full((B,), k, device=x0.device), prior, memory, keep, ego, bev)
                sample = ddim_step(normalise(layers[-1][0] - prior[:, None]), k, sample, self.abar)
        commands = len(self.anchors)
        per_command = [{"trajectories": w[:, None].expand(-1, commands, -1, -1, -1),
                        "mode_logits": s[:, None].expand(-1, commands, -1)} for w, s in layers]
        return {**per_command[-1], "layers": per_command, "gate": gate, "prior": prior}
