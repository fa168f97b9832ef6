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

residual="zero_init" (ours) returns Q + fused with no normalisation, the fused part's last layer
initialised to zero: the module starts as the identity, so a planner with it starts where the
planner without it does, and b can only add what training finds in it.

Both branches run in one call: each branch keeps its own attention (or MLP) and LayerNorm
weights, stacked along a first axis (BranchLinear), and the branches' queries and features are
stacked along it too. At batch 1 the module's cost is per-call overhead, so one batched matrix
product per layer instead of one per branch makes the module about a third cheaper.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

FUSION_INPUTS = ("vertices", "scale")
FUSION_MODES = ("attention", "concat")
FUSION_RESIDUALS = ("norm", "zero_init")
POSITION_UNIT = 10.0  # metres; positions enter the encoder as mu / 10, scales as log b


class BranchLinear(nn.Module):
    """One nn.Linear per branch, applied to the branches' inputs stacked along the first axis:
    (n_branches, B, N, n_in) -> (n_branches, B, N, n_out)."""

    def __init__(self, n_branches: int, n_in: int, n_out: int, initialise: bool = True):
        """initialise=False leaves the weights to the owner's `initialise_branch` calls."""
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_branches, n_in, n_out))  # x @ weight, per branch
        self.bias = nn.Parameter(torch.empty(n_branches, 1, n_out))
        for i in range(n_branches if initialise else 0):
            self.initialise_branch(i)

    @torch.no_grad()
    def initialise_branch(self, i: int):
        """Branch i's weights drawn exactly as nn.Linear(n_in, n_out) draws its own (the same
        random numbers in the same order), so the module starts where per-branch nn.Linear layers did."""
        n_in, n_out = self.weight.shape[1:]
        weight = nn.init.kaiming_uniform_(torch.empty(n_out, n_in), a=math.sqrt(5))  # nn.Linear.reset_parameters
        bias = nn.init.uniform_(torch.empty(n_out), -1 / math.sqrt(n_in), 1 / math.sqrt(n_in))
        self.weight[i], self.bias[i, 0] = weight.T, bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x.flatten(1, -2), self.weight).view(*x.shape[:-1], -1)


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
        self.fusion_input, self.mode, self.residual = fusion_input, mode, residual
        per_vertex = 4 if fusion_input == "vertices" else 2
        # Uncer_enc: per-vertex layer, max over the element's vertices, then a layer per element
        # (pooling in the middle keeps the second layer's cost per element, not per vertex)
        self.vertex_layer = nn.Linear(per_vertex, d)
        self.element_layer = nn.Linear(d, d)
        self.branches = tuple(branches)
        n = len(self.branches)
        # per branch: cross-attention over the branch's features (paper) or an MLP of [query, own feature] (code)
        if mode == "attention":
            self.combine = CrossAttention(d, heads, n)
            last = self.combine.out
        else:
            self.combine = nn.ModuleDict({"hidden": BranchLinear(n, 2 * d, d, initialise=False),
                                          "out": BranchLinear(n, d, d, initialise=False)})
            initialise_branch_by_branch(list(self.combine.values()))
            last = self.combine["out"]
        if residual == "zero_init":
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
        else:  # one LayerNorm per branch (weight, bias)
            self.norm_weight = nn.Parameter(torch.ones(n, d))
            self.norm_bias = nn.Parameter(torch.zeros(n, d))
        self.record_weights = False  # set True to keep the attention weights (slower), for the notebooks
        self.last_weights: dict[str, torch.Tensor] = {}  # branch -> (B, N, N + 1), head-averaged, key 0 the null key

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Checkpoints saved when each branch was a module of its own (combine.<branch>.<layer>,
        norm.<branch>) load into the stacked weights."""
        layers = {"query": "query", "key_value": "key_value", "out": "out"} if self.mode == "attention" else {"0": "hidden", "2": "out"}
        for old, new in layers.items():
            for part in ("weight", "bias"):
                keys = [f"{prefix}combine.{branch}.{old}.{part}" for branch in self.branches]
                if all(k in state_dict for k in keys):
                    per_branch = [state_dict.pop(k) for k in keys]
                    state_dict[f"{prefix}combine.{new}.{part}"] = torch.stack(
                        [w.T if part == "weight" else w[None] for w in per_branch])
        for part in ("weight", "bias"):
            keys = [f"{prefix}norm.{branch}.{part}" for branch in self.branches]
            if all(k in state_dict for k in keys):
                state_dict[f"{prefix}norm_{part}"] = torch.stack([state_dict.pop(k) for k in keys])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def encode(self, mu: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Uncertainty features E^u (B, N, d) of elements with vertices mu, b (B, N, V, 2) in metres."""
        log_b = torch.log(b.clamp_min(1e-6))  # a noiseless world (noise_mult 0) has b = 0
        parts = [log_b] if self.fusion_input == "scale" else [mu / POSITION_UNIT, log_b]
        # max_v relu(z_v) = relu(max_v z_v), values and gradients alike: the ReLU runs on one row
        # per element instead of one per vertex (in a planner step on 32 map elements of 20
        # vertices, the per-vertex ReLU and its backward were a seventh of the step)
        return self.element_layer(F.relu(self.vertex_layer(torch.cat(parts, dim=-1)).amax(dim=-2)))

    def forward(self, inputs: dict) -> dict:
        """inputs: branch ("map", "agent") -> (queries (B, N, d), mu, b (B, N, V, 2), keep (B, N):
        the elements that are keys), for each of the module's branches -> branch -> its
        uncertainty-aware queries (B, N, d). The branches' N may differ (the shorter is padded)."""
        parts = [inputs[name] for name in self.branches]
        size = max(q.shape[1] for q, *_ in parts)
        queries = torch.stack([_pad(q, size) for q, *_ in parts])                   # (n, B, N, d)
        features = torch.stack([_pad(self.encode(mu, b), size) for _, mu, b, _ in parts])
        if self.mode == "concat":  # padded elements get a feature too; the planner masks them anyway
            fused = self.combine["out"](F.relu(self.combine["hidden"](torch.cat([queries, features], -1))))
        else:
            keep = torch.stack([_pad(torch.ones(q.shape[:2], dtype=torch.bool, device=q.device) if keep is None else keep, size)
                                for q, *_, keep in parts])                                 # (n, B, N)
            fused, weights = self.combine(queries, F.pad(features, (0, 0, 1, 0)),    # the null key first
                                          F.pad(keep, (1, 0), value=True), self.record_weights)
            if weights is not None:
                self.last_weights = {name: w[:, :q.shape[1], :q.shape[1] + 1]
                                     for name, w, (q, *_) in zip(self.branches, weights, parts)}
        out = {name: (q + f)[:, :own.shape[1]] for name, q, f, (own, *_) in zip(self.branches, queries, fused, parts)}
        if self.residual == "norm":  # LayerNorm per branch (a stacked one would round differently)
            out = {name: F.layer_norm(o, o.shape[-1:], w, b) for (name, o), w, b in zip(out.items(), self.norm_weight, self.norm_bias)}
        return out


def initialise_branch_by_branch(layers: list[BranchLinear]):
    """Every layer of the first branch, then of the next: the order in which one module per branch
    (each with these layers, as nn.Linear) drew its weights."""
    for i in range(len(layers[0].weight)):
        for layer in layers:
            layer.initialise_branch(i)


def _pad(x: torch.Tensor, size: int) -> torch.Tensor:
    """x (B, N, ...) padded with zeros (False) to N = size along its second axis."""
    if x.shape[1] == size:
        return x
    return torch.cat([x, x.new_zeros(x.shape[0], size - x.shape[1], *x.shape[2:])], 1)


class CrossAttention(nn.Module):
    """Multi-head cross-attention, one set of nn.MultiheadAttention's parameters per branch, the
    branches stacked along the first axis, in a few fused calls: at batch 1 the fusion's cost is
    mostly per-call overhead, which nn.MultiheadAttention's many checks multiply."""

    def __init__(self, d: int, heads: int, n_branches: int = 1):
        super().__init__()
        self.heads = heads
        self.query = BranchLinear(n_branches, d, d, initialise=False)
        self.key_value = BranchLinear(n_branches, d, 2 * d, initialise=False)
        self.out = BranchLinear(n_branches, d, d, initialise=False)
        initialise_branch_by_branch([self.query, self.key_value, self.out])

    def forward(self, x: torch.Tensor, memory: torch.Tensor, keep: torch.Tensor | None = None,
                record_weights: bool = False):
        """x (n, B, N, d) attends to memory (n, B, M, d), where keep (n, B, M) is True (default:
        all) -> (n, B, N, d), and the (n, B, N, M) head-averaged weights when record_weights."""
        n, B = x.shape[:2]
        q = self.query(x).flatten(0, 1).unflatten(-1, (self.heads, -1)).transpose(1, 2)   # (n B, h, N, d/h)
        k, v = self.key_value(memory).flatten(0, 1).unflatten(-1, (2, self.heads, -1)).permute(2, 0, 3, 1, 4)
        mask = None if keep is None else keep.flatten(0, 1)[:, None, None, :]
        if record_weights:
            logits = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5
            weights = torch.softmax(logits if mask is None else logits.masked_fill(~mask, float("-inf")), dim=-1)
            attended = weights @ v
            weights = weights.mean(1).unflatten(0, (n, B))
        else:
            attended, weights = F.scaled_dot_product_attention(q, k, v, attn_mask=mask), None
        return self.out(attended.transpose(1, 2).flatten(2).unflatten(0, (n, B))), weights
