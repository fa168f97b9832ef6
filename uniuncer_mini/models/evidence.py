"""Reading the raster where perception puts things: an agent's patch and its velocity reading
(AgentPatch, velocity_readout), and the patch around each predicted vertex (VertexEvidence, ours,
not the paper's): for the Laplace head's b, and for where a map vertex lies.

The world's sensor leaves every vertex's evidence fainter as its b grows (`world.sensor.evidence_weight`),
and a noisy line is jagged where its vertices scatter. The decoder queries that the paper's head
reads b from see the BEV only through 8 x 8 tokens of 6 m, far coarser than a vertex's evidence, so
their b can follow little but range. A reader samples a PATCH x PATCH window of raster pixels
centred on each predicted vertex (where the vertex is, not where the query's cell is) and maps it,
with the vertex's position, to what the model asks of it: an offset of the head's raw scale
(scale_evidence="patch": b = softplus(raw + offset)) and, for map vertices with map_refine, a
move of the vertex towards the evidence it sits on. Its last layer starts at zero, so a model
with readers starts as the paper's heads.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from ..world.sensor import CHANNELS, velocity_from_levels
from .planner import VELOCITY_UNIT

SCALE_EVIDENCE = ("query", "patch")  # b from the decoder query only (paper), or + the raster around each vertex
POSITION_UNIT = 10.0                 # metres: a vertex's position enters the reader as xy / 10 (its range)
# the BEV the learned perception's positions are in (WorldConfig's default; runconfig refuses another
# for it) and the default resolution (64 x 64 pixels); another resolution reaches the model as
# ModelConfig.resolution, which sets the proposal grid and the patch readers' pixel spacing
RASTER_BEV_X, RASTER_BEV_Y, RASTER_RESOLUTION = (-12.0, 36.0), (-24.0, 24.0), 0.75  # metres
BEV_CENTRE = torch.tensor([sum(RASTER_BEV_X) / 2, sum(RASTER_BEV_Y) / 2])  # (12, 0)
BEV_HALF = torch.tensor([(RASTER_BEV_X[1] - RASTER_BEV_X[0]) / 2, (RASTER_BEV_Y[1] - RASTER_BEV_Y[0]) / 2])  # (24, 24)
MAP_EVIDENCE_CHANNELS = [0, 1, 2, 3]    # lane dividers, road boundaries, crossings, stop lines
MOTION_CHANNELS = [CHANNELS.index(name) for name in (  # where each agent was, how it moves now
    "vehicles_t0", "vulnerable_t0", "vehicles_t-1", "vulnerable_t-1", "vehicles_t-2", "vulnerable_t-2",
    "velocity_x_t0", "velocity_y_t0")]
AGENT_EVIDENCE_CHANNELS = MOTION_CHANNELS[:2]  # where an agent's vertices leave evidence now
VELOCITY_CHANNELS = MOTION_CHANNELS[-2:]
READOUT_REACH = 2                       # pixels: how far from a predicted centre the velocity readout looks


def patch_offsets(size: int, resolution: float = 0.75) -> torch.Tensor:
    """(size, size, 2) metres from a patch's centre pixel to each of its pixels (rows along x)."""
    steps = (torch.arange(size) - size // 2) * resolution
    return torch.stack(torch.meshgrid(steps, steps, indexing="ij"), -1)


def sample_patches(raster: torch.Tensor, channels: list[int], points: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """raster (B, C, H, W), points (B, N, 2) m, offsets (P, P, 2) m -> (B, N, len(channels), P, P):
    the raster bilinearly sampled at each point plus each offset, 0 off the raster."""
    B, N = points.shape[:2]
    P = offsets.shape[0]
    xy = points[:, :, None, None] + offsets                                   # (B, N, P, P, 2)
    grid = ((xy - BEV_CENTRE) / BEV_HALF).flip(-1).reshape(B, N * P, P, 2)    # grid_sample: (column = y, row = x)
    sampled = nn.functional.grid_sample(raster[:, channels], grid, align_corners=False)  # (B, C, N P, P)
    return sampled.unflatten(2, (N, P)).permute(0, 2, 1, 3, 4)


class AgentPatch(nn.Module):
    """An agent seen up close: a patch of the dynamic channels (t0, t-1, t-2, velocity), PATCH x PATCH raster
    pixels in the ego frame around a centre, through a small CNN -> (B, A, d). The encoder's 3 m
    cells are too coarse for an agent's heading (a car is 2.4 x 6 pixels) and its motion (at
    10 m/s, 7 pixels per frame); a patch shows both, and how faint the agent's evidence is."""
    PATCH = 21                # pixels: +-7.5 m at 0.75 m per pixel, an agent's last second at up to 15 m/s

    def __init__(self, d: int, resolution: float = 0.75):
        super().__init__()
        side = math.ceil(math.ceil(self.PATCH / 2) / 2)  # after two stride-2 layers
        self.cnn = nn.Sequential(nn.Conv2d(len(MOTION_CHANNELS), 16, 3, stride=2, padding=1), nn.ReLU(),
                                 nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten(),
                                 nn.Linear(32 * side * side, d))
        self.register_buffer("offsets", patch_offsets(self.PATCH, resolution))

    def patches(self, raster, centre):
        """raster (B, C, H, W), centre (B, A, 2) m -> (B A, len(MOTION_CHANNELS), P, P), 0 off the raster."""
        return sample_patches(raster, MOTION_CHANNELS, centre.detach(), self.offsets).flatten(0, 1)

    def forward(self, raster, centre):
        """raster (B, C, H, W); centre (B, A, 2) m -> (B, A, d)."""
        return self.cnn(self.patches(raster, centre)).unflatten(0, centre.shape[:2])


def velocity_readout(raster: torch.Tensor, centre: torch.Tensor, reach: int = READOUT_REACH) -> torch.Tensor:
    """raster (B, C, H, W) in [0, 1], centre (B, A, 2) m -> (B, A, 3): the velocity sensor's reading
    in the pixel nearest each centre that holds one, within `reach` pixels of the pixel under it
    (vx, vy in VELOCITY_UNIT, sensor.velocity_from_levels), and 1 where there is one (else 0, 0, 0).
    Associating a radar return with a detection by where it lies, as radar-camera fusion does
    (CenterFusion): the world writes each reading over the pixels near its rendered centre."""
    B, _, H, W = raster.shape
    size = raster.new_tensor([H, W])
    pixel_size = 2 * BEV_HALF / size
    centre = centre.detach()
    steps = torch.arange(-reach, reach + 1, device=raster.device)
    offsets = torch.stack(torch.meshgrid(steps, steps, indexing="ij"), -1).flatten(0, 1)          # (K, 2)
    cell = ((centre - (BEV_CENTRE - BEV_HALF)) / pixel_size).floor()[:, :, None] + offsets         # (B, A, K, 2)
    inside = ((cell >= 0) & (cell < size)).all(-1)
    dist2 = ((BEV_CENTRE - BEV_HALF + (cell + 0.5) * pixel_size - centre[:, :, None]) ** 2).sum(-1)
    cell = torch.minimum(cell.clamp(min=0), size - 1).long()
    flat = (cell[..., 0] * W + cell[..., 1]).flatten(1)[:, None].expand(-1, 2, -1)                # (B, 2, A K)
    level = (raster[:, VELOCITY_CHANNELS].flatten(2).gather(2, flat) * 255).round()
    level = level.transpose(1, 2).unflatten(1, cell.shape[1:3])                                   # (B, A, K, 2)
    held = inside & (level[..., 0] > 0)
    nearest = torch.where(held, dist2, torch.inf).argmin(-1)[..., None, None].expand(-1, -1, 1, 2)
    level = level.gather(2, nearest)[:, :, 0]
    seen = held.any(-1)
    velocity = torch.where(seen[..., None], velocity_from_levels(level) / VELOCITY_UNIT, torch.zeros_like(level))
    return torch.cat([velocity, seen[..., None].to(velocity.dtype)], -1)


class VertexEvidence(nn.Module):
    PATCH = 5  # pixels: +-1.9 m at 0.75 m per pixel, wider than the model's localisation error (about 0.4 m)

    def __init__(self, channels: list[int], outputs: int = 2, resolution: float = 0.75, hidden: int = 32):
        """channels: the raster channels that hold this branch's evidence; outputs: what is read per vertex."""
        super().__init__()
        self.channels = list(channels)
        self.register_buffer("offsets", patch_offsets(self.PATCH, resolution))
        self.mlp = nn.Sequential(nn.Linear(len(self.channels) * self.PATCH ** 2 + 2, hidden), nn.ReLU(),
                                 nn.Linear(hidden, outputs))
        nn.init.zeros_(self.mlp[-1].weight)  # starts as the paper's head: no offset until training finds one
        nn.init.zeros_(self.mlp[-1].bias)

    def patches(self, raster: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
        """raster (B, C, H, W), vertices (B, N, V, 2) m -> (B, N, V, len(channels) P P), 0 off the raster."""
        B, N, V = vertices.shape[:3]
        return sample_patches(raster, self.channels, vertices.flatten(1, 2), self.offsets).flatten(2).unflatten(1, (N, V))

    def forward(self, raster: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
        """raster (B, C, H, W), vertices (B, N, V, 2) m -> what is read (B, N, V, outputs). The
        vertices are where to look: no gradient flows into their locations through the sampling."""
        vertices = vertices.detach()
        return self.mlp(torch.cat([self.patches(raster, vertices), vertices / POSITION_UNIT], -1))
