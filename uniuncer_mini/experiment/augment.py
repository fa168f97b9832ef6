"""Translation of training scenes by whole pixels: the first stage's augmentation (RunConfig.shift_augment).

In this world the ego drives on a lane centre and lanes are 3.5 m wide, so a map head can place the
lines from where they always are and read little of the raster; its error is then not the sensor's
noise, and a b fitted to that error cannot follow the noise (issue 9). Shifting each training scene,
raster and labels together, by a few pixels makes where a line lies something only the raster tells.
A shift by whole pixels is exact: the raster's pixels move, nothing is resampled. Measured, it
does not make b follow the noise: the head localises worse without the layout (median error 0.18
-> 0.27 m) and its error still does not grow with the noise (results/reference/probe_shift).
"""
from __future__ import annotations

import numpy as np
import torch

# batch keys holding positions in the ego frame (metres, x and y first), and the class key whose
# slots (>= 0) are real: padding slots are left as they are
POSITION_KEYS = {"map_points": "map_class", "map_noisy": "map_class", "agent_box": "agent_class",
                 "agent_vertices": "agent_class", "agent_noisy": "agent_class", "agent_future": "agent_class"}


def draw_shifts(seed: int, step: int, n: int, max_pixels: int) -> np.ndarray:
    """(n, 2) whole-pixel shifts in x and y, uniform in [-max_pixels, max_pixels], from the stream
    (seed, step): the same shifts for the same training step, so a resumed training repeats them."""
    return np.random.default_rng([seed, step]).integers(-max_pixels, max_pixels + 1, size=(n, 2))


def shift_raster(raster: torch.Tensor, shifts: np.ndarray) -> torch.Tensor:
    """(B, C, H, W) raster, H along x and W along y, each scene's content moved by its (dx, dy)
    pixels; what comes in at the edges is empty (0)."""
    out = torch.zeros_like(raster)
    h, w = raster.shape[-2:]
    for k, (dx, dy) in enumerate(shifts.tolist()):
        out[k, :, max(dx, 0):h + min(dx, 0), max(dy, 0):w + min(dy, 0)] = \
            raster[k, :, max(-dx, 0):h - max(dx, 0), max(-dy, 0):w - max(dy, 0)]
    return out


def shift_scenes(batch: dict, shifts: np.ndarray, resolution: float) -> dict:
    """The batch with each scene translated by shifts[k] pixels (resolution metres each): its raster
    and every position of its real elements and agents. The ego's own arrays (its status, its
    future) stay: a shifted scene is the ego somewhere else on the same road."""
    out = dict(batch)
    if "raster" in batch:
        out["raster"] = shift_raster(batch["raster"], shifts)
    metres = torch.as_tensor(shifts * resolution)
    for key, class_key in POSITION_KEYS.items():
        if key not in batch:
            continue
        value = batch[key].clone()
        real = batch[class_key] >= 0                                   # (B, slots)
        offset = metres.to(value.dtype).view(len(shifts), *(1,) * (value.dim() - 2), 2)
        moved = value[..., :2] + offset
        mask = real.view(*real.shape, *(1,) * (value.dim() - 2))
        value[..., :2] = torch.where(mask, moved, value[..., :2])
        out[key] = value
    return out
