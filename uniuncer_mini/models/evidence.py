"""What the raster shows around each predicted vertex (ours, not the paper's): for the Laplace
head's b, and for where a map vertex lies.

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

import torch
from torch import nn

SCALE_EVIDENCE = ("query", "patch")  # b from the decoder query only (paper), or + the raster around each vertex
POSITION_UNIT = 10.0                 # metres: a vertex's position enters the reader as xy / 10 (its range)


class VertexEvidence(nn.Module):
    PATCH = 5  # pixels: +-1.9 m at 0.75 m per pixel, wider than the model's localisation error (about 0.4 m)

    def __init__(self, channels: list[int], bev_centre: torch.Tensor, bev_half: torch.Tensor,
                 outputs: int = 2, resolution: float = 0.75, hidden: int = 32):
        """channels: the raster channels that hold this branch's evidence; bev_centre, bev_half:
        the raster's extent (m), for grid_sample's coordinates; outputs: what is read per vertex."""
        super().__init__()
        self.channels = list(channels)
        steps = (torch.arange(self.PATCH) - self.PATCH // 2) * resolution
        self.register_buffer("offsets", torch.stack(torch.meshgrid(steps, steps, indexing="ij"), -1))  # (P, P, 2) m
        self.register_buffer("bev_centre", bev_centre.clone())
        self.register_buffer("bev_half", bev_half.clone())
        self.mlp = nn.Sequential(nn.Linear(len(self.channels) * self.PATCH ** 2 + 2, hidden), nn.ReLU(),
                                 nn.Linear(hidden, outputs))
        nn.init.zeros_(self.mlp[-1].weight)  # starts as the paper's head: no offset until training finds one
        nn.init.zeros_(self.mlp[-1].bias)

    def patches(self, raster: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
        """raster (B, C, H, W), vertices (B, N, V, 2) m -> (B, N, V, len(channels) P P), 0 off the raster."""
        B, N, V = vertices.shape[:3]
        xy = vertices[..., None, None, :] + self.offsets                                # (B, N, V, P, P, 2)
        grid = ((xy - self.bev_centre) / self.bev_half).flip(-1).reshape(B, N * V * self.PATCH, self.PATCH, 2)
        sampled = nn.functional.grid_sample(raster[:, self.channels], grid, align_corners=False)  # (B, C, N V P, P)
        sampled = sampled.unflatten(2, (N * V, self.PATCH)).permute(0, 2, 1, 3, 4)           # (B, N V, C, P, P)
        return sampled.flatten(2).unflatten(1, (N, V))

    def forward(self, raster: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
        """raster (B, C, H, W), vertices (B, N, V, 2) m -> what is read (B, N, V, outputs). The
        vertices are where to look: no gradient flows into their locations through the sampling."""
        vertices = vertices.detach()
        return self.mlp(torch.cat([self.patches(raster, vertices), vertices / POSITION_UNIT], -1))
