"""The uncertainty fusion module (paper section "Uncertainty Fusion Module").

E^u = Uncer_enc(V_hat): one MLP encoder, shared by the static and the dynamic branch as in the
paper's notation, embeds every predicted vertex (mu and b per axis, or b only as in the official
code), max-pools over an element's vertices (PointNet-style) and projects to a d-dim uncertainty
feature. The queries of each branch then attend to their branch's features with their own
multi-head cross-attention, Q^uncer = Attention(Q, E^u, E^u), and Q^uncer replaces Q downstream.
As in the mmcv attention blocks SparseDrive uses, the attention output is added to its input
(residual) and normalised. Elements outside the keep mask (padding, "no object") are no keys; a
zero "null" key is always there, so a scene with nothing in a branch attends to nothing.

mode="concat" is the official code's variant: each query is concatenated with its own element's
uncertainty feature and passed through an MLP (residual and normalised as above), so an element's
b reaches its own token directly instead of through attention over the whole branch.

mode="film" (ours) conditions each query on its own element's feature multiplicatively (FiLM:
Q * gamma + beta, gamma and beta an MLP of the feature), so a token can be turned down as its b
grows, which an additive update cannot do in one step.

residual="zero_init" (ours) returns Q + fused with no normalisation, the fused part's last layer
initialised to zero: the module starts as the identity, so a planner with it starts where the
planner without it does, and b can only add what training finds in it.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

FUSION_INPUTS = ("vertices", "scale")
FUSION_MODES = ("attention", "concat", "film")
FUSION_RESIDUALS = ("norm", "zero_init")
POSITION_UNIT = 10.0  # metres; positions enter the encoder as mu / 10, scales as log b


def log_scale(b: torch.Tensor) -> torch.Tensor:
    """log b as every way in for b reads it; a noiseless world (noise_mult 0) has b = 0, hence the floor."""
    return torch.log(b.clamp_min(1e-6))


class UncertaintyFusion(nn.Module):
    def __init__(self, d: int, branches: tuple[str, ...], heads: int = 4, fusion_input: str = "vertices",
                 mode: str = "attention", residual: str = "norm"):
        super().__init__()
        if fusion_input not in FUSION_INPUTS:
            raise ValueError(f"fusion_input must be one of {FUSION_INPUTS}, got {fusion_input!r}")
        if mode not in FUSION_MODES:
            raise ValueError(f"mode must be one of {FUSION_MODES}, got {mode!r}")
        if residual not in FUSION_RESIDUALS:
            raise ValueError(f"residual must be one of {FUSION_RESIDUALS}, got {residual!r}")
        self.fusion_input, self.mode = fusion_input, mode
        per_vertex = 4 if fusion_input == "vertices" else 2
        # Uncer_enc: per-vertex layer, max over the element's vertices, then a layer per element
        # (pooling in the middle keeps the second layer's cost per element, not per vertex)
        self.vertex_layer = nn.Linear(per_vertex, d)
        self.element_layer = nn.Linear(d, d)
        self.branches = branches
        # per branch: cross-attention over the branch's features (paper), an MLP of [query, own feature]
        # (code), or an MLP of the own feature to FiLM's (gamma, beta) (ours)
        self.combine = nn.ModuleDict({name: CrossAttention(d, heads) if mode == "attention" else
                                      nn.Sequential(nn.Linear(2 * d, d), nn.ReLU(), nn.Linear(d, d)) if mode == "concat" else
                                      nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 2 * d)) for name in branches})
        self.norm = nn.ModuleDict({name: nn.LayerNorm(d) if residual == "norm" else nn.Identity() for name in branches})
        if residual == "zero_init":
            for combine in self.combine.values():
                last = combine.out if mode == "attention" else combine[-1]
                nn.init.zeros_(last.weight)
                nn.init.zeros_(last.bias)
        self.record_weights = False  # set True to keep the attention weights (slower), for the notebooks
        self.last_weights: dict[str, torch.Tensor] = {}  # branch -> (B, N, N + 1), head-averaged, key 0 the null key

    def encode(self, mu: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Uncertainty features E^u (B, N, d) of elements with vertices mu, b (B, N, V, 2) in metres."""
        log_b = log_scale(b)
        parts = [log_b] if self.fusion_input == "scale" else [mu / POSITION_UNIT, log_b]
        # max_v relu(z_v) = relu(max_v z_v), values and gradients alike: the ReLU runs on one row
        # per element instead of one per vertex (in a planner step on 32 map elements of 20
        # vertices, the per-vertex ReLU and its backward were a seventh of the step)
        return self.element_layer(F.relu(self.vertex_layer(torch.cat(parts, dim=-1)).amax(dim=-2)))

    def forward(self, branch: str, queries: torch.Tensor, mu: torch.Tensor, b: torch.Tensor,
                keep: torch.Tensor | None = None) -> torch.Tensor:
        """queries (B, N, d) of one branch ("map" or "agent"), keep (B, N) the elements that are
        keys (default all) -> uncertainty-aware queries (B, N, d)."""
        features = self.encode(mu, b)
        if self.mode == "concat":  # padded elements get a feature too; the planner masks them anyway
            return self.norm[branch](queries + self.combine[branch](torch.cat([queries, features], -1)))
        if self.mode == "film":
            gamma, beta = self.combine[branch](features).chunk(2, -1)
            return self.norm[branch](queries + queries * gamma + beta)
        features = torch.cat([features.new_zeros(len(features), 1, features.shape[-1]), features], 1)
        keep = torch.ones(features.shape[:2], dtype=torch.bool, device=features.device) if keep is None else F.pad(keep, (1, 0), value=True)
        fused, weights = self.combine[branch](queries, features, keep, self.record_weights)
        if weights is not None:
            self.last_weights[branch] = weights
        return self.norm[branch](queries + fused)


class CrossAttention(nn.Module):
    """Multi-head cross-attention (the parameters of nn.MultiheadAttention) in a few fused calls:
    at batch 1 the fusion's cost is mostly per-call overhead, which nn.MultiheadAttention's many
    checks multiply."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.query = nn.Linear(d, d)
        self.key_value = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, memory: torch.Tensor, keep: torch.Tensor | None = None,
                record_weights: bool = False):
        """x (B, N, d) attends to memory (B, M, d), where keep (B, M) is True (default: all) ->
        (B, N, d), and the (B, N, M) head-averaged weights when record_weights."""
        q = self.query(x).unflatten(-1, (self.heads, -1)).transpose(1, 2)              # (B, h, N, d/h)
        k, v = self.key_value(memory).unflatten(-1, (2, self.heads, -1)).permute(2, 0, 3, 1, 4)
        mask = None if keep is None else keep[:, None, None, :]
        if record_weights:
            logits = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5
            weights = torch.softmax(logits if mask is None else logits.masked_fill(~mask, float("-inf")), dim=-1)
            attended = weights @ v
            weights = weights.mean(1)
        else:
            attended, weights = F.scaled_dot_product_attention(q, k, v, attn_mask=mask), None
        return self.out(attended.transpose(1, 2).flatten(2)), weights
