"""The uncertainty fusion module (paper section "Uncertainty Fusion Module").

E^u = Uncer_enc(V_hat): one MLP encoder, shared by the static and the dynamic branch as in the
paper's notation, embeds every predicted vertex (mu and b per axis, or b only as in the official
code) and max-pools over an element's vertices into a d-dim uncertainty feature. The queries of
each branch then attend to their branch's features with their own multi-head cross-attention,
Q^uncer = Attention(Q, E^u, E^u), and Q^uncer replaces Q downstream. As in the mmcv attention
blocks SparseDrive uses, the attention output is added to its input (residual) and normalised.
"""
from __future__ import annotations

import torch
from torch import nn

FUSION_INPUTS = ("vertices", "scale")
POSITION_UNIT = 10.0  # metres; positions enter the encoder as mu / 10, scales as log b


class UncertaintyFusion(nn.Module):
    def __init__(self, d: int, branches: tuple[str, ...], heads: int = 4, fusion_input: str = "vertices"):
        super().__init__()
        if fusion_input not in FUSION_INPUTS:
            raise ValueError(f"fusion_input must be one of {FUSION_INPUTS}, got {fusion_input!r}")
        self.fusion_input = fusion_input
        per_vertex = 4 if fusion_input == "vertices" else 2
        self.encoder = nn.Sequential(nn.Linear(per_vertex, d), nn.ReLU(), nn.Linear(d, d))  # Uncer_enc
        self.attention = nn.ModuleDict({name: nn.MultiheadAttention(d, heads, batch_first=True) for name in branches})
        self.norm = nn.ModuleDict({name: nn.LayerNorm(d) for name in branches})
        self.last_weights: dict[str, torch.Tensor] = {}  # branch -> (B, N, N) attention weights, for the notebooks

    def encode(self, mu: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Uncertainty features E^u (B, N, d) of elements with vertices mu, b (B, N, V, 2) in metres."""
        parts = [torch.log(b)] if self.fusion_input == "scale" else [mu / POSITION_UNIT, torch.log(b)]
        return self.encoder(torch.cat(parts, dim=-1)).amax(dim=-2)

    def forward(self, branch: str, queries: torch.Tensor, mu: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """queries (B, N, d) of one branch ("map" or "agent") -> uncertainty-aware queries (B, N, d)."""
        features = self.encode(mu, b)
        fused, self.last_weights[branch] = self.attention[branch](queries, features, features, need_weights=True)
        return self.norm[branch](queries + fused)
