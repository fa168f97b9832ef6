"""The sensor: where aleatoric uncertainty comes from.

Every vertex the model is asked to predict (20 per map element, 5 per agent: 4 corners + centre)
is rendered at a position drawn from Laplace(true, b) per axis, and b is stored (the draws of an
element's vertices independent, or correlated with WorldConfig.noise_correlation: `draw_noise`). b grows with
range, with occlusion (ray cast from the ego), on the sides of a vehicle that face away from the
ego, on worn paint, and in the stage2 split; all of it scales with WorldConfig.noise_mult. With
WorldConfig.element_noise_spread each element's b also carries a factor of its own (`element_factor`),
which nothing in the element's geometry tells: only its b, or its evidence, shows it.

Every vertex leaves evidence, and its intensity fades as its b grows (`evidence_weight`), so an
ideal observer of the raster could read b back: a far corner or worn paint is faint, not absent.
Every agent's velocity is measured too (a Doppler-like sensor, as a radar grid has: the true
velocity plus Laplace noise of scale WorldConfig.velocity_noise times its centre's b) and written
into two velocity channels, vx and vy, over the pixels within VELOCITY_FOOTPRINT of its rendered
centre (the nearest centre's where two footprints meet), as the level velocity_levels(v) in 1..255
with 0 where nothing was measured: one pixel under a detection reads its velocity, as a radar
return is associated with a camera detection by where it lies. It shows what an agent is doing
now, which no history of positions shows once it brakes or turns.
The rendered vertices are splatted into a BEV raster: rows along x, columns along y,
raster[c, i, j] covers x in [bev_x[0] + i * res, + res), y in [bev_y[0] + j * res, + res).
"""
from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr

from ..geometry import NEXT_CORNER, segments_cross, vector_lengths
from .config import WorldConfig

CHANNELS = ("lane_divider", "road_boundary", "ped_crossing", "stop_line_red_yellow",
            "vehicles_t-3", "vehicles_t-2", "vehicles_t-1", "vehicles_t0",
            "vulnerable_t-3", "vulnerable_t-2", "vulnerable_t-1", "vulnerable_t0",
            "velocity_x_t0", "velocity_y_t0")
VELOCITY_RANGE = 16.0     # m/s: the velocity channels' levels 1..255 span -this..+this
VELOCITY_HALF_LEVELS = 127  # levels from -VELOCITY_RANGE to 0 (and 0 to +VELOCITY_RANGE): 0.126 m/s a level
VELOCITY_FOOTPRINT = 1.5  # metres: the pixels (by their centres) within this of a rendered centre hold its reading
SATURATION = 3.0       # evidence that fills a raster pixel (uint8 255)
SAMPLE_SPACING = 0.25  # metres between splatted samples along a rendered segment
FADE_SCALE = 0.2      # metres: evidence of a vertex with mean scale b has intensity min(1, FADE_SCALE / b)
FADE_FLOOR = 0.05     # the faintest evidence a vertex leaves


def noise_scale(cfg: WorldConfig, pts: np.ndarray, occluded: np.ndarray, hidden: np.ndarray, stage2: bool,
                worn_paint: np.ndarray | None = None) -> np.ndarray:
    """Laplace scale (..., 2) per axis of vertices at pts (..., 2): grows with range, occlusion,
    hidden sides and worn paint, and is larger along the viewing ray (range error) than across it."""
    r = vector_lengths(pts)
    b = cfg.noise_mult * cfg.noise_base * (1 + cfg.noise_range_gain * r)
    b = b * (1 + cfg.occlusion_noise_gain * occluded) * (1 + cfg.hidden_side_gain * hidden)
    if worn_paint is not None:
        b = b * (1 + cfg.worn_noise_gain * worn_paint)
    if stage2:
        b = b * cfg.stage2_noise_mult
    bearing = np.arctan2(pts[..., 1], pts[..., 0])
    aniso = cfg.radial_anisotropy
    return np.stack([b * (1 + aniso * np.abs(np.cos(bearing))), b * (1 + aniso * np.abs(np.sin(bearing)))], axis=-1)


def element_factor(rng, cfg: WorldConfig, n: int) -> np.ndarray:
    """(n,) factors on the b of n elements, one each: log-normal with mean 1 and s.d. of the log
    WorldConfig.element_noise_spread. At 0 they are ones and nothing is drawn (the world as before)."""
    spread = cfg.element_noise_spread
    if spread == 0:
        return np.ones(n)
    return np.exp(spread * rng.standard_normal(n) - spread ** 2 / 2)


def draw_noise(rng, scale: np.ndarray, correlation: float, along_line: bool) -> np.ndarray:
    """Laplace(0, b) noise for vertices with scale b (..., V, 2), V the vertices of an element.
    correlation 0: independent draws. Otherwise the draws of an element are correlated through a
    Gaussian copula, each still exactly Laplace(0, b): along a line (along_line) neighbours have
    this correlation (AR(1): a stretch of line shifts together), for a box every pair of its
    vertices has it (the detection is off as a whole). Independent noise averages out over an
    element's vertices, for the planner and for the model alike; correlated noise does not."""
    if correlation == 0:
        return rng.laplace(0.0, scale)
    g = rng.standard_normal(scale.shape)
    if along_line:
        z = np.empty_like(g)
        z[..., 0, :] = g[..., 0, :]
        for i in range(1, scale.shape[-2]):
            z[..., i, :] = correlation * z[..., i - 1, :] + np.sqrt(1 - correlation ** 2) * g[..., i, :]
    else:
        shared = rng.standard_normal(scale.shape[:-2] + (1, scale.shape[-1]))
        z = np.sqrt(correlation) * shared + np.sqrt(1 - correlation) * g
    # the Laplace quantile of u = Phi(z): b sign(z) (-log(2 Phi(-|z|))), in logs for the tails
    return -scale * np.sign(z) * (np.log(2.0) + log_ndtr(-np.abs(z)))


def evidence_weight(scale: np.ndarray) -> np.ndarray:
    """(...,) intensity of the evidence a vertex with scale (..., 2) leaves: 1 up to FADE_SCALE of
    mean scale, then fading as 1 / b (down to FADE_FLOOR)."""
    b = scale.mean(-1)
    return np.clip(FADE_SCALE / np.maximum(b, FADE_SCALE), FADE_FLOOR, 1.0)


def occlusion(points: np.ndarray, boxes: np.ndarray, owner: np.ndarray | None = None) -> np.ndarray:
    """(N,) True where the ray from the ego (origin) to a point crosses an edge of a box (B, 4, 2)
    that does not belong to the point itself (owner: (N,) box index or -1)."""
    if not len(boxes) or not len(points):
        return np.zeros(len(points), dtype=bool)
    e0 = boxes.reshape(-1, 2)[None]
    e1 = boxes[:, NEXT_CORNER].reshape(-1, 2)[None]
    hits = segments_cross(np.zeros((1, 1, 2)), points[:, None], e0, e1)   # (N, B*4)
    if owner is not None:
        hits &= np.repeat(np.arange(len(boxes)), 4)[None] != owner[:, None]
    return hits.any(axis=1)


def visible_sides(corners: np.ndarray) -> np.ndarray:
    """(A, 4) True for the box edges (corner k to k+1) that face the ego at the origin."""
    nxt = corners[:, NEXT_CORNER]
    edge = nxt - corners
    centre = corners.mean(axis=1, keepdims=True)
    mid = 0.5 * (corners + nxt)
    normal = np.stack([edge[..., 1], -edge[..., 0]], -1)
    normal *= np.sign(((mid - centre) * normal).sum(-1, keepdims=True))  # point outwards
    return (normal * -mid).sum(-1) > 0


def worn(rng, n_elements: int, n_points: int, share: float) -> np.ndarray:
    """(M, P) False on worn paint: some elements lose one contiguous stretch, about `share` of all points."""
    keep = np.ones((n_elements, n_points), dtype=bool)
    if share <= 0:
        return keep
    p = min(1.0, 2 * share)
    length = max(1, round(n_points * share / p))
    for m in np.flatnonzero(rng.random(n_elements) < p):
        start = int(rng.integers(0, n_points - length + 1))
        keep[m, start:start + length] = False
    return keep


def velocity_levels(velocity: np.ndarray) -> np.ndarray:
    """uint8 level 1..255 of a velocity component v (m/s), rounded; level 0 means no reading."""
    return (1 + np.rint((np.clip(velocity / VELOCITY_RANGE, -1, 1) + 1) * VELOCITY_HALF_LEVELS)).astype(np.uint8)


def velocity_from_levels(level):
    """The inverse of velocity_levels (numpy or torch), for levels >= 1."""
    return ((level - 1) / VELOCITY_HALF_LEVELS - 1) * VELOCITY_RANGE


def velocity_channels(cfg: WorldConfig, centre: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(2, H, W) uint8: every pixel whose centre lies within VELOCITY_FOOTPRINT of a rendered centre
    ((N, 2) m) holds velocity_levels of the reading ((N, 2) m/s) of the nearest one; 0 elsewhere."""
    h, w = cfg.grid_shape
    out = np.zeros((2, h * w), np.uint8)
    if not len(centre):
        return out.reshape(2, h, w)
    reach = int(np.ceil(VELOCITY_FOOTPRINT / cfg.resolution))
    steps = np.arange(-reach, reach + 1)
    cell = np.floor((centre - (cfg.bev_x[0], cfg.bev_y[0])) / cfg.resolution).astype(int)   # pixel under each centre
    i = cell[:, 0, None, None] + steps[:, None]                                            # (N, K, 1)
    j = cell[:, 1, None, None] + steps[None, :]                                            # (N, 1, K)
    dist2 = ((cfg.bev_x[0] + (i + 0.5) * cfg.resolution - centre[:, 0, None, None]) ** 2
             + (cfg.bev_y[0] + (j + 0.5) * cfg.resolution - centre[:, 1, None, None]) ** 2)   # (N, K, K)
    i, j = np.broadcast_to(i, dist2.shape), np.broadcast_to(j, dist2.shape)
    owner = np.broadcast_to(np.arange(len(centre))[:, None, None], dist2.shape)
    ok = (dist2 <= VELOCITY_FOOTPRINT ** 2) & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    pixel, dist2, owner = (i * w + j)[ok], dist2[ok], owner[ok]
    order = np.lexsort((dist2, pixel))                              # per pixel, the nearest centre first
    pixel, first = np.unique(pixel[order], return_index=True)
    out[:, pixel] = velocity_levels(velocity)[owner[order][first]].T
    return out.reshape(2, h, w)


def _per_item(weight, n: int) -> np.ndarray:
    """A weight given once (scalar) or per item, as an array (n,)."""
    w = np.asarray(weight, float)
    return np.full(n, w) if w.ndim == 0 else w


class Raster:
    """Accumulates anti-aliased samples per channel, then quantises to uint8. The calls only record
    their segments; render samples all of them at once (the same values as call by call)."""

    def __init__(self, cfg: WorldConfig):
        self.h, self.w = cfg.grid_shape
        self.x0, self.y0, self.res = cfg.bev_x[0], cfg.bev_y[0], cfg.resolution
        self.parts: list[tuple] = []  # per call: channel, a, b - a, samples per segment, weights at a and b

    def points(self, channel: int, pts: np.ndarray, weight):
        pts = np.asarray(pts, float).reshape(-1, 2)
        weight = _per_item(weight, len(pts))
        self.parts.append((channel, pts, np.zeros_like(pts), np.ones(len(pts), int), weight, weight))

    def segments(self, channel: int, a: np.ndarray, b: np.ndarray, weight_a, weight_b=None):
        """Sample straight segments a->b ((S, 2) each) every SAMPLE_SPACING metres, the intensity
        going linearly from weight_a at a to weight_b at b (default: weight_a all along)."""
        if not len(a):
            return
        d = b - a  # in the points' own dtype, as the count of samples is
        n = np.maximum(1, np.ceil(vector_lengths(d) / SAMPLE_SPACING).astype(int))
        wa = _per_item(weight_a, len(a))
        self.parts.append((channel, a, d, n, wa, wa if weight_b is None else _per_item(weight_b, len(a))))

    def _samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(channel, point (N, 2), weight) of every sample, call after call."""
        n = np.concatenate([p[3] for p in self.parts])
        seg = np.arange(len(n)).repeat(n)
        frac = (np.arange(len(seg)) - (n.cumsum() - n)[seg]) / n[seg]
        a = np.concatenate([np.asarray(p[1], float) for p in self.parts])
        d = np.concatenate([np.asarray(p[2], float) for p in self.parts])
        wa = np.concatenate([p[4] for p in self.parts])
        wb = np.concatenate([p[5] for p in self.parts])
        channel = np.repeat([p[0] for p in self.parts], [len(p[3]) for p in self.parts])
        return channel[seg], a[seg] + d[seg] * frac[:, None], wa[seg] + (wb[seg] - wa[seg]) * frac

    def render(self, n_channels: int) -> np.ndarray:
        out = np.zeros(n_channels * self.h * self.w)
        if self.parts:
            ch, pts, wts = self._samples()
            u = (pts[:, 0] - self.x0) / self.res - 0.5
            v = (pts[:, 1] - self.y0) / self.res - 0.5
            i0, j0 = np.floor(u).astype(int), np.floor(v).astype(int)
            # samples that touch the raster, into one of a pixel wider on every side (cropped below)
            ok = (i0 >= -1) & (i0 < self.h) & (j0 >= -1) & (j0 < self.w)
            ch, wts, i0, j0, u, v = ch[ok], wts[ok], i0[ok], j0[ok], u[ok], v[ok]
            fu, fv = u - i0, v - j0
            hp, wp = self.h + 2, self.w + 2
            flat = (ch * hp + i0 + 1) * wp + j0 + 1
            size = n_channels * hp * wp
            padded = np.bincount(flat, weights=wts * ((1 - fu) * (1 - fv)), minlength=size)  # = 0 + it, bit for bit
            for shift, wt in ((wp, fu * (1 - fv)), (1, (1 - fu) * fv), (wp + 1, fu * fv)):
                padded += np.bincount(flat + shift, weights=wts * wt, minlength=size)
            out = padded.reshape(n_channels, hp, wp)[:, 1:-1, 1:-1].ravel()
        # about 3 samples fall on a pixel a line crosses: a line of full evidence reaches about half
        # the scale, so where lines meet (a corner) their evidence adds up instead of clipping (out >= 0)
        return np.minimum(out * (255 / SATURATION), 255).astype(np.uint8).reshape(n_channels, self.h, self.w)
