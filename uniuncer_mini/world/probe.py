"""Can b be read off the raster? A probe: a small network on the raster patch around each rendered
vertex, plus its range, regresses the world's log b. If it learns b on held-out scenes, the stored
b is what an ideal observer of the raster could know, and calibration against it is fair.

    patches, range, log_b, far = vertex_patches(data, "agent")
    probe = fit_probe(train part) ; spearman(probe(held-out part), log_b)
"""
from __future__ import annotations

import numpy as np
import torch
from scipy import stats
from torch import nn

from .config import WorldConfig
from .sensor import CHANNELS

PATCH = 9  # pixels on a side
VEHICLE_T0, VULNERABLE_T0 = CHANNELS.index("vehicles_t0"), CHANNELS.index("vulnerable_t0")


def vertex_patches(data: dict, branch: str, cfg: WorldConfig = WorldConfig()) -> dict:
    """For every valid vertex of a branch ("map" or "agent") whose patch lies in the raster: its
    PATCH x PATCH patch of the channel it was rendered into (float, 0..1), its range (m), its true
    log b (mean over the axes), and for agents whether it is a far-side corner."""
    half = PATCH // 2
    if branch == "agent":
        verts, scale, cls = data["agent_noisy"], data["agent_scale"], data["agent_class"]
        channel = np.where(np.isin(cls, (2, 3)), VULNERABLE_T0, VEHICLE_T0)[..., None].repeat(verts.shape[2], -1)
        far = ~data["agent_seen"]
    else:
        verts, scale, cls = data["map_noisy"], data["map_scale"], data["map_class"]
        channel = np.broadcast_to(np.maximum(cls, 0)[..., None], verts.shape[:3])
        far = np.zeros(verts.shape[:3], bool)
    valid = np.broadcast_to((cls >= 0)[..., None], verts.shape[:3])
    i = np.floor((verts[..., 0] - cfg.bev_x[0]) / cfg.resolution).astype(int)
    j = np.floor((verts[..., 1] - cfg.bev_y[0]) / cfg.resolution).astype(int)
    h, w = cfg.grid_shape
    inside = valid & (i >= half) & (i < h - half) & (j >= half) & (j < w - half)
    s, e, v = np.nonzero(inside)
    offsets = np.arange(-half, half + 1)
    rows = i[s, e, v][:, None, None] + offsets[None, :, None]
    cols = j[s, e, v][:, None, None] + offsets[None, None, :]
    patches = data["raster"][s[:, None, None], channel[s, e, v][:, None, None], rows, cols].astype(np.float32) / 255
    return {"patch": patches, "range": np.linalg.norm(verts[s, e, v], axis=-1).astype(np.float32),
            "log_b": np.log(scale[s, e, v].mean(-1)).astype(np.float32), "far": far[s, e, v], "scene": s}


class Probe(nn.Module):
    """Two conv layers on the patch, plus the range, to log b."""

    def __init__(self, width: int = 16):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(1, width, 3), nn.ReLU(), nn.Conv2d(width, width, 3), nn.ReLU(),
                                  nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(width + 1, 32), nn.ReLU(), nn.Linear(32, 1))

    def forward(self, patch: torch.Tensor, rng: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([self.conv(patch[:, None]), rng[:, None] / 30.0], 1))[:, 0]


def fit_probe(samples: dict, steps: int = 600, batch: int = 256, seed: int = 0) -> Probe:
    torch.manual_seed(seed)
    probe = Probe()
    optimiser = torch.optim.Adam(probe.parameters(), lr=3e-3)
    patch, rng, target = (torch.as_tensor(samples[k]) for k in ("patch", "range", "log_b"))
    order = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(patch), (batch,), generator=order)
        loss = (probe(patch[idx], rng[idx]) - target[idx]).pow(2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return probe.eval()


@torch.no_grad()
def probe_spearman(probe: Probe, samples: dict, where: np.ndarray | None = None) -> float:
    """Spearman correlation of the probe's log b with the true log b (on the samples `where`)."""
    pred = probe(torch.as_tensor(samples["patch"]), torch.as_tensor(samples["range"])).numpy()
    sel = slice(None) if where is None else where
    return float(stats.spearmanr(pred[sel], samples["log_b"][sel]).statistic)
