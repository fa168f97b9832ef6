"""The uncertainty-aware gate (paper section "Uncertainty-aware Gate").

The uncertainty-aware queries Q^uncer (N, d) are pooled into one context c = sum_i alpha_i q_i with
alpha = softmax(f_attn(q)); a sigmoid of a linear projection of c gives
  - gate_target="temporal": g in [0, 1]^T, one weight per history step, broadcast over the temporal
    features (N_tq, T, d) (the paper's SparseDrive variant);
  - gate_target="ego": g in [0, 1]^(L x T), one weight per ego-status feature and step (the
    variant for planners that take the ego-status history).
"""
from __future__ import annotations

import torch
from torch import nn

GATE_TARGETS = ("temporal", "ego")


class UncertaintyGate(nn.Module):
    def __init__(self, d: int, steps: int, target: str = "temporal", features: int = 8, bias_init: float = 0.0):
        super().__init__()
        if target not in GATE_TARGETS:
            raise ValueError(f"gate_target must be one of {GATE_TARGETS}, got {target!r}")
        self.target, self.steps, self.features = target, steps, features
        self.attn = nn.Linear(d, 1)  # f_attn
        self.gate = nn.Linear(d, steps if target == "temporal" else features * steps)  # f_gate^(t) or f_gate^(e)
        nn.init.constant_(self.gate.bias, bias_init)  # the official code starts at 1.0 (gate ~0.73)

    def forward(self, queries: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        """queries (B, N, d), pooled over those where keep (B, N) is True (default all; a scene
        with none pools to 0) -> gate (B, T) for "temporal", (B, T, L) for "ego" (history-major)."""
        logits = self.attn(queries)
        if keep is not None:
            logits = torch.where(keep[..., None], logits, float("-inf"))
        alpha = torch.nan_to_num(torch.softmax(logits, dim=1))  # (B, N, 1); all masked -> 0
        context = (alpha * queries).sum(dim=1)
        g = torch.sigmoid(self.gate(context))
        return g if self.target == "temporal" else g.unflatten(-1, (self.steps, self.features))

    @staticmethod
    def apply(gate: torch.Tensor, history: torch.Tensor) -> torch.Tensor:
        """Gated history: temporal features (B, N_tq, T, d) times gate (B, T); or ego status (B, T, L)
        times gate (B, T, L)."""
        if history.dim() == 4:
            return history * gate[:, None, :, None]
        return history * gate
