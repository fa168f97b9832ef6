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
        self._stacked_cache = None  # _stacked's (key, weights)
        self._stacked_params: dict[tuple, list] = {}  # branch names -> the parameters _stacked's key reads

    def vertex_inputs(self, mu: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """(..., V, 2) vertices mu and scales b in metres -> (..., V, 4 or 2) what Uncer_enc reads per vertex."""
        log_b = log_scale(b)
        return log_b if self.fusion_input == "scale" else torch.cat([mu / POSITION_UNIT, log_b], dim=-1)

    def encode(self, mu: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Uncertainty features E^u (B, N, d) of elements with vertices mu, b (B, N, V, 2) in metres."""
        # max_v relu(z_v) = relu(max_v z_v), values and gradients alike: the ReLU runs on one row
        # per element instead of one per vertex (in a planner step on 32 map elements of 20
        # vertices, the per-vertex ReLU and its backward were a seventh of the step)
        return self.element_layer(F.relu(self.vertex_layer(self.vertex_inputs(mu, b)).amax(dim=-2)))

    def fuse(self, inputs: dict[str, tuple]) -> dict[str, torch.Tensor]:
        """Every branch at once: inputs[branch] = forward's (queries, mu, b, keep) -> {branch:
        uncertainty-aware queries}. Without gradients (evaluation, inference) the attention fusion
        of both branches runs as one call (`_fuse_merged`): the same function in 30 % fewer
        calls, which is what the full model's batch-1 latency pays for. With gradients it runs
        branch by branch: there the merged layout's padding and stacking make a training step
        slower (results/reference/probes/fusion_branches_merged.py)."""
        if len(inputs) < 2 or self.mode != "attention" or self.record_weights or torch.is_grad_enabled():
            return {name: self(name, *args) for name, args in inputs.items()}
        return self._fuse_merged(inputs)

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

    def _fuse_merged(self, inputs: dict[str, tuple]) -> dict[str, torch.Tensor]:
        """forward for every branch, each layer one call over all: the shared encoder over every
        branch's vertices, then the branches' attention as one batched product with their weights
        stacked (branch-major rows), queries and keys padded to the longest branch (padded keys
        masked out, padded queries dropped). Every op counts here: at batch 1 each costs about as
        much as its arithmetic."""
        names = list(inputs)
        queries, mu, b, keep = zip(*(inputs[name] for name in names))
        B, d, nb = queries[0].shape[0], queries[0].shape[-1], len(names)
        sizes, vertices = [q.shape[1] for q in queries], [m.shape[-2] for m in mu]
        n = max(sizes)
        h = self.vertex_layer(self.vertex_inputs(torch.cat([m.flatten(1, 2) for m in mu], 1),
                                                 torch.cat([s.flatten(1, 2) for s in b], 1)))
        # (branches, B, n + 1, d) keys: slot 0 the null key, then the branch's elements, padding up to n.
        # Each branch's max over its vertices is written into its slots, and the element layer runs
        # over every slot: the padding's features (the layer's bias) are masked out below
        pooled = h.new_zeros(nb, B, n + 1, d)
        for i, (part, size, v) in enumerate(zip(h.split([s * v for s, v in zip(sizes, vertices)], 1), sizes, vertices)):
            torch.amax(part.unflatten(1, (size, v)), -2, out=pooled[i, :, 1:size + 1])
        keys = self.element_layer(pooled.relu_())
        keys[:, :, 0].zero_()
        # (branches, B, 1, n + 1) attention bias: 0 for the null key and kept elements, -inf elsewhere
        bias = h.new_full((nb, B, 1, n + 1), float("-inf"))
        bias[..., 0].zero_()
        x = h.new_zeros(nb, B, n, d)  # (branches, B, n, d) queries, zeros up to n (dropped at the end)
        for i, (q, k, size) in enumerate(zip(queries, keep, sizes)):
            x[i, :, :size] = q
            if k is None:
                bias[i, :, 0, 1:size + 1].zero_()
            else:
                bias[i, :, 0, 1:size + 1].masked_fill_(k, 0.0)
        (wq, bq), (wkv, bkv), (wo, bo), norm = self._stacked(names)
        heads = self.combine[names[0]].heads
        x = x.view(nb, B * n, d)
        q = torch.baddbmm(bq, x, wq).view(nb * B, n, heads, -1).transpose(1, 2)
        k, v = torch.baddbmm(bkv, keys.view(nb, -1, d), wkv).view(nb * B, n + 1, 2, heads, -1).permute(2, 0, 3, 1, 4)
        attended = F.scaled_dot_product_attention(q, k, v, attn_mask=bias.view(nb * B, 1, 1, n + 1))
        out = torch.baddbmm(x, attended.transpose(1, 2).reshape(nb, B * n, d), wo) + bo
        if norm is not None:
            out = torch.addcmul(norm[1], F.layer_norm(out, (d,), eps=self.norm[names[0]].eps), norm[0])
        out = out.view(nb, B, n, d)
        return {name: out[i, :, :size] for i, (name, size) in enumerate(zip(names, sizes))}

    def _stacked(self, names: list[str]) -> tuple:
        """The branches' attention weights stacked for batched products, (branches, in, out) and
        biases (branches, 1, out), and their LayerNorm's (weight, bias) or None; cached while no
        parameter changes (an optimiser step or a load bumps a tensor's version)."""
        attention, norms = [self.combine[name] for name in names], [self.norm[name] for name in names]
        names = tuple(names)
        if names not in self._stacked_params:  # walking the modules' parameters took a tenth of the merged call
            self._stacked_params[names] = [p for module in attention + norms for p in module.parameters()]
        key = (names, tuple((p.data_ptr(), p._version) for p in self._stacked_params[names]))
        if self._stacked_cache is None or self._stacked_cache[0] != key:
            with torch.no_grad():
                layers = tuple((torch.stack([getattr(a, layer).weight for a in attention]).transpose(1, 2).contiguous(),
                                torch.stack([getattr(a, layer).bias for a in attention])[:, None])
                               for layer in ("query", "key_value", "out"))
                norm = ((torch.stack([m.weight for m in norms])[:, None], torch.stack([m.bias for m in norms])[:, None])
                        if isinstance(norms[0], nn.LayerNorm) else None)
            self._stacked_cache = (key, layers + (norm,))
        return self._stacked_cache[1]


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
