"""Hungarian matching of predictions to ground truth (scipy's linear_sum_assignment), per sample.

Cost = class cost + L1 cost on vertices (mean absolute error over vertices and axes, in metres).
A map polyline has no direction a raster could show, so its L1 cost is the smaller of the
forward and reversed vertex order (as in MapTR); the chosen order is returned with the match.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

CLASS_WEIGHT = 2.0  # cost of a probability 1 of the wrong class, relative to 1 m of vertex error


def vertex_cost(pred: torch.Tensor, gt: torch.Tensor, symmetric: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """L1 cost (..., Q, G) between predicted (..., Q, V, 2) and true (..., G, V, 2) vertices, and
    (..., Q, G) True where the reversed order of the true vertices was cheaper."""
    cost = (pred[..., :, None, :, :] - gt[..., None, :, :, :]).abs().mean(dim=(-1, -2))
    if not symmetric:
        return cost, torch.zeros_like(cost, dtype=torch.bool)
    reverse = (pred[..., :, None, :, :] - gt.flip(-2)[..., None, :, :, :]).abs().mean(dim=(-1, -2))
    return torch.minimum(cost, reverse), reverse < cost


def match(logits: torch.Tensor, vertices: torch.Tensor, gt_class: torch.Tensor, gt_vertices: torch.Tensor,
          symmetric: bool) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """For each sample: (query index, gt slot index, reversed) of the optimal one-to-one matching.

    logits (B, Q, C+1) with the last class "no object"; vertices (B, Q, V, 2); gt_class (B, G) with
    -1 padding; gt_vertices (B, G, V, 2). The costs of the whole batch, padding slots included, in
    one call (per sample they were a twelfth of a training step's time in small ops); each
    sample's assignment then reads its own slots' columns."""
    with torch.no_grad():
        prob = logits.softmax(-1)
        geo, reversed_ = vertex_cost(vertices, gt_vertices, symmetric)                      # (B, Q, G)
        slot_class = gt_class.clamp(min=0).long()[:, None].expand(-1, logits.shape[1], -1)   # padding reads class 0
        cost = (geo - CLASS_WEIGHT * prob.gather(-1, slot_class)).numpy()
        reversed_, valid = reversed_.numpy(), (gt_class >= 0).numpy()
    out = []
    for i in range(len(cost)):
        slots = np.flatnonzero(valid[i])
        if len(slots) == 0:
            out.append((np.zeros(0, int), np.zeros(0, int), np.zeros(0, bool)))
            continue
        q, g = linear_sum_assignment(cost[i][:, slots])
        out.append((q, slots[g], reversed_[i][q, slots[g]]))
    return out


def gather_matched(matches, *slot_values: torch.Tensor):
    """Flat (batch index, query index, gt slot) tensors of all K matches, and each of slot_values
    (B, G, V, ...) (true vertices, true scales) gathered at the matched slots as (K, V, ...), in
    the matched vertex order (reversed where the match chose so)."""
    b = np.concatenate([np.full(len(q), i) for i, (q, _, _) in enumerate(matches)]).astype(int)
    q = np.concatenate([m[0] for m in matches]).astype(int)
    g = np.concatenate([m[1] for m in matches]).astype(int)
    rev = torch.as_tensor(np.concatenate([m[2] for m in matches]).astype(bool))
    aligned = [torch.where(rev[:, None, None], v[b, g].flip(-2), v[b, g]) for v in slot_values]
    return torch.as_tensor(b), torch.as_tensor(q), torch.as_tensor(g), aligned
