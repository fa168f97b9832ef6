"""The Laplace head (the paper's unified uncertainty head) and the scores of a Laplace prediction.

A vertex is predicted as Laplace(mu, b) per axis. Minimising L1 is maximum likelihood under a
Laplace with a fixed scale, so the head generalises the usual regression head by also predicting
b. Scores (REFERENCE.md section 6): NLL = log(2b) + |y - mu| / b; CRPS = b (|z| + exp(-|z|) - 3/4);
PIT u = F(y), uniform when calibrated.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

SCALE_ACTIVATIONS = ("softplus", "clamp")
EPS = 1e-6          # the paper: softplus(x) + 1e-6
CLAMP_MIN = 1e-3    # the official code: clamp(softplus(x), 1e-3, max)


def positive_scale(raw: torch.Tensor, activation: str = "softplus", clamp_max: float = 5.0) -> torch.Tensor:
    """Raw network output -> scale b > 0. "softplus": the paper's softplus + 1e-6; "clamp": the
    official code's clamp(softplus, 1e-3, clamp_max) (5 for map vertices, 10 for boxes)."""
    if activation == "softplus":
        return F.softplus(raw) + EPS
    if activation == "clamp":
        return F.softplus(raw).clamp(CLAMP_MIN, clamp_max)
    raise ValueError(f"scale activation must be one of {SCALE_ACTIVATIONS}, got {activation!r}")


class LaplaceHead(nn.Module):
    """The probabilistic head f_p: query (..., d) -> location parameters (..., n_loc) and the
    Laplace scale b (..., n_vertices, 2) of each predicted vertex and axis.

    The location parameters are the vertices themselves for map elements and the box
    (x, y, w, l, yaw) for agents; the model turns them into the vertex locations mu. With
    laplace=False this is the deterministic baseline head: the same MLP, no b (None)."""

    def __init__(self, d: int, n_loc: int, n_vertices: int, laplace: bool, activation: str = "softplus",
                 clamp_max: float = 5.0):
        super().__init__()
        if activation not in SCALE_ACTIVATIONS:
            raise ValueError(f"scale activation must be one of {SCALE_ACTIVATIONS}, got {activation!r}")
        self.n_loc, self.n_vertices, self.laplace = n_loc, n_vertices, laplace
        self.activation, self.clamp_max = activation, clamp_max
        self.mlp = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, n_loc + (n_vertices * 2 if laplace else 0)))

    def forward(self, q: torch.Tensor):
        """q (..., d) -> (loc, b), b None for the deterministic head."""
        loc, raw_b = self.raw(q)
        return loc, None if raw_b is None else self.scale(raw_b)

    def raw(self, q: torch.Tensor):
        """q (..., d) -> (loc, raw scale (..., n_vertices, 2) before the activation, or None): for a
        model that adds to the raw scale what it reads elsewhere (evidence.VertexEvidence)."""
        out = self.mlp(q)
        loc = out[..., :self.n_loc]
        return loc, out[..., self.n_loc:].unflatten(-1, (self.n_vertices, 2)) if self.laplace else None

    def scale(self, raw_b: torch.Tensor) -> torch.Tensor:
        return positive_scale(raw_b, self.activation, self.clamp_max)


def nll(mu: torch.Tensor, b: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Elementwise negative log-likelihood of y under Laplace(mu, b)."""
    return torch.log(2 * b) + (y - mu).abs() / b


def crps(mu, b, y):
    """Elementwise closed-form CRPS of Laplace(mu, b) at y (same units as y). Works on numpy or torch."""
    lib = torch if isinstance(mu, torch.Tensor) else np
    z = lib.abs((y - mu) / b)
    return b * (z + lib.exp(-z) - 0.75)


def pit(mu: np.ndarray, b: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Probability integral transform F(y) of Laplace(mu, b)."""
    d = y - mu
    return 0.5 - 0.5 * np.sign(d) * np.expm1(-np.abs(d) / b)


def coverage(u: np.ndarray, p: float) -> float:
    """Share of observations inside the central p-interval, from their PIT values u."""
    return float(np.mean(np.abs(2 * u - 1) <= p))


def miscalibration_area(u: np.ndarray, levels: int = 101) -> float:
    """Area between the observed coverage curve of central p-intervals and the diagonal, p in [0, 1]."""
    ps = np.linspace(0, 1, levels)
    width = np.abs(2 * np.asarray(u).ravel() - 1)
    observed = np.searchsorted(np.sort(width), ps, side="right") / width.size
    return float(np.trapezoid(np.abs(observed - ps), ps))


RECALIBRATION_LEVELS = (0.5, 0.9)                          # the central intervals a recalibration aims at
RECALIBRATION_FACTORS = np.exp(np.linspace(np.log(0.2), np.log(5.0), 401))  # the factors it tries


def recalibration_factor(mu: np.ndarray, b: np.ndarray, y: np.ndarray, levels=RECALIBRATION_LEVELS) -> float:
    """One factor s on b (post-hoc recalibration, as temperature scaling for classifiers): of
    RECALIBRATION_FACTORS, the s whose Laplace(mu, s b) misses the nominal coverage of the central
    `levels` intervals least at its worst level. Fit it on validation scenes, apply it to others."""
    return joint_recalibration_factor([(mu, b, y)], levels)


def joint_recalibration_factor(groups, levels=RECALIBRATION_LEVELS) -> float:
    """recalibration_factor for several groups of (mu, b, y) at once (validation scenes of each
    split): the s whose worst miss over every group and level is least, so that one b is as right
    as it can be on each split, whatever their sizes."""
    worst = np.zeros(len(RECALIBRATION_FACTORS))
    for mu, b, y in groups:
        width = np.sort(np.abs(np.asarray(y, np.float64) - np.asarray(mu, np.float64)).ravel()
                        / np.asarray(b, np.float64).ravel())
        # the central p-interval of Laplace(mu, s b) holds y exactly when |y - mu| / b <= -s ln(1 - p)
        for p in levels:
            covered = np.searchsorted(width, -RECALIBRATION_FACTORS * np.log1p(-p), side="right") / width.size
            worst = np.maximum(worst, np.abs(covered - p))
    return float(RECALIBRATION_FACTORS[int(np.argmin(worst))])


def scores(mu: np.ndarray, b: np.ndarray, y: np.ndarray, true_scale: np.ndarray | None = None) -> dict:
    """Uncertainty scores over flattened (vertex, axis) predictions: NLL, CRPS (m), coverage of the
    central 50 % and 90 % intervals, miscalibration area and, given the world's true scale, the
    Spearman correlation between predicted and true scale."""
    from scipy.stats import spearmanr

    mu, b, y = (np.asarray(a, dtype=np.float64).ravel() for a in (mu, b, y))
    if mu.size == 0:
        return {}
    u = pit(mu, b, y)
    out = {"nll": float(np.mean(np.log(2 * b) + np.abs(y - mu) / b)), "crps": float(np.mean(crps(mu, b, y))),
           "cov50": coverage(u, 0.5), "cov90": coverage(u, 0.9), "miscal": miscalibration_area(u),
           "mean_b": float(np.mean(b))}
    if true_scale is not None:
        out["spearman"] = float(spearmanr(b, np.asarray(true_scale, dtype=np.float64).ravel()).statistic)
    return out
