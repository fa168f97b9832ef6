"""Plane geometry shared by the world, the metrics and the plots: boxes, polygons, polylines.

Frames: the ego frame at the current time, x forward, y to the left, metres, yaw from +x towards +y.
Boxes are (x, y, w, l, yaw): w across the heading, l along it.
"""
from __future__ import annotations

import numpy as np
from matplotlib.path import Path

# nuScenes ego box used by the open-loop collision metric (REFERENCE.md section 3)
EGO_LENGTH = 4.084
EGO_WIDTH = 1.85
EGO_CENTRE_SHIFT = 0.5  # the box centre lies this far ahead of the planned waypoint
NEXT_CORNER = [1, 2, 3, 0]  # the outline of a box runs from corner k to corner k + 1


def box_corners(x, y, w, l, yaw) -> np.ndarray:
    """Corners (..., 4, 2) in the order front-left, front-right, rear-right, rear-left."""
    x, y, w, l, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, w, l, yaw)))
    c, s = np.cos(yaw), np.sin(yaw)
    along = np.array([0.5, 0.5, -0.5, -0.5])   # multiples of l along the heading
    across = np.array([0.5, -0.5, -0.5, 0.5])  # multiples of w to the left
    dx = along * l[..., None]
    dy = across * w[..., None]
    cx = x[..., None] + c[..., None] * dx - s[..., None] * dy
    cy = y[..., None] + s[..., None] * dx + c[..., None] * dy
    return np.stack([cx, cy], axis=-1)


def box_to_vertices(boxes: np.ndarray) -> np.ndarray:
    """The paper's online conversion: a box (..., 5) = (x, y, w, l, yaw) -> 5 BEV vertices (..., 5, 2),
    the 4 corners (front-left, front-right, rear-right, rear-left) then the centre."""
    boxes = np.asarray(boxes, dtype=np.float64)
    corners = box_corners(boxes[..., 0], boxes[..., 1], boxes[..., 2], boxes[..., 3], boxes[..., 4])
    return np.concatenate([corners, boxes[..., None, :2]], axis=-2)


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test for convex quadrilaterals a (..., 4, 2) and b (..., 4, 2), broadcast;
    True where they intersect (touching counts). Pairs whose circumscribing circles (about the
    corners' mean) are apart cannot intersect and skip the test."""
    a, b = np.broadcast_arrays(a, b)
    ca, cb = a.mean(-2), b.mean(-2)
    reach = vector_lengths(a - ca[..., None, :]).max(-1) + vector_lengths(b - cb[..., None, :]).max(-1)
    near = vector_lengths(ca - cb) <= reach + 1e-9
    overlap = np.zeros(a.shape[:-2], dtype=bool)
    if near.any():
        overlap[near] = _separating_axes_overlap(a[near], b[near])
    return overlap


def _separating_axes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """polygons_overlap's test itself, for (N, 4, 2) pairs."""
    overlap = np.ones(a.shape[:-2], dtype=bool)
    for poly in (a, b):
        edges = poly[..., NEXT_CORNER, :] - poly
        normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)  # (..., 4, 2)
        pa = np.einsum("...kd,...jd->...kj", normals, a)  # (..., 4 axes, 4 points)
        pb = np.einsum("...kd,...jd->...kj", normals, b)
        separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))
        overlap &= ~separated.any(-1)
    return overlap


def yaw_from_trajectory(traj: np.ndarray) -> np.ndarray:
    """Heading of each waypoint of (..., T, 2) trajectories by central differences with the origin
    prepended, as in SparseDrive's planning metric; forward (0) when first to last waypoint is < 0.5 m."""
    traj = np.asarray(traj, dtype=np.float64)
    full = np.concatenate([np.zeros_like(traj[..., :1, :]), traj], axis=-2)
    nxt = np.concatenate([full[..., 2:, :], full[..., -1:, :]], axis=-2)
    diff = nxt - full[..., :-1, :]
    # the last waypoint: backward difference
    diff[..., -1, :] = full[..., -1, :] - full[..., -2, :]
    yaw = np.arctan2(diff[..., 1], diff[..., 0])
    still = vector_lengths(traj[..., -1, :] - traj[..., 0, :]) < 0.5
    return np.where(still[..., None], 0.0, yaw)


def ego_box_corners(traj: np.ndarray, yaw: np.ndarray | None = None) -> np.ndarray:
    """Ego box corners (..., T, 4, 2) at each waypoint: 4.084 x 1.85 m, centre 0.5 m ahead."""
    if yaw is None:
        yaw = yaw_from_trajectory(traj)
    cx = traj[..., 0] + EGO_CENTRE_SHIFT * np.cos(yaw)
    cy = traj[..., 1] + EGO_CENTRE_SHIFT * np.sin(yaw)
    return box_corners(cx, cy, EGO_WIDTH, EGO_LENGTH, yaw)


def trajectory_collisions(traj: np.ndarray, agent_future: np.ndarray, agent_size: np.ndarray,
                          agent_valid: np.ndarray) -> np.ndarray:
    """Per-step collision (..., T) bool of the ego box along trajectories (..., T, 2) with agents
    whose future poses are (..., A, T, 3) = (x, y, yaw), sizes (..., A, 2) = (w, l), valid (..., A, T)."""
    ego = ego_box_corners(traj)  # (..., T, 4, 2)
    agents = box_corners(agent_future[..., 0], agent_future[..., 1], agent_size[..., None, 0],
                         agent_size[..., None, 1], agent_future[..., 2])  # (..., A, T, 4, 2)
    hit = polygons_overlap(ego[..., None, :, :, :], agents) & agent_valid.astype(bool)
    return hit.any(axis=-2)


def points_in_any_polygon(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """(N,) True where a point (N, 2) lies inside at least one polygon (each (P, 2)); edges count."""
    inside = np.zeros(len(points), dtype=bool)
    for poly in polygons:
        rest = np.flatnonzero(~inside)  # only the points no polygon holds yet
        if not len(rest):
            break
        pts = points[rest]
        inside[rest] = Path(poly).contains_points(pts, radius=1e-6) | Path(poly[::-1]).contains_points(pts, radius=1e-6)
    return inside


def vector_lengths(v: np.ndarray) -> np.ndarray:
    """(...,) Euclidean lengths of vectors (..., 2): np.linalg.norm(v, axis=-1), the same bits,
    without its Python overhead (the world calls this on arrays of a few dozen vectors)."""
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


def polyline_lengths(pts: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) of a polyline (N, 2), starting at 0."""
    out = np.zeros(len(pts))
    vector_lengths(pts[1:] - pts[:-1]).cumsum(out=out[1:])
    return out


def resample_polyline(pts: np.ndarray, n: int, lengths: np.ndarray | None = None) -> np.ndarray:
    """n >= 2 points equally spaced by arc length along the polyline (N, 2), end points kept;
    `lengths`: its polyline_lengths, where the caller has them."""
    s = polyline_lengths(pts) if lengths is None else lengths
    if s[-1] <= 0:
        return np.repeat(pts[:1], n, axis=0)
    t = np.arange(n) * (s[-1] / (n - 1))  # np.linspace(0, s[-1], n) without its Python overhead
    t[-1] = s[-1]
    out = np.empty((n, 2))
    out[:, 0] = np.interp(t, s, pts[:, 0])
    out[:, 1] = np.interp(t, s, pts[:, 1])
    return out


def densify(pts: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline (N, 2) to points about `spacing` apart."""
    s = polyline_lengths(pts)
    return resample_polyline(pts, max(2, int(np.ceil(s[-1] / spacing)) + 1), s)


def clip_polyline(pts: np.ndarray, x_range, y_range, spacing: float = 0.5, min_length: float = 2.0) -> list[np.ndarray]:
    """Parts of a polyline inside the rectangle, each a dense polyline; parts under min_length dropped."""
    dense = densify(pts, spacing)
    inside = ((dense[:, 0] >= x_range[0]) & (dense[:, 0] <= x_range[1]) &
              (dense[:, 1] >= y_range[0]) & (dense[:, 1] <= y_range[1]))
    if not inside.any():
        return []
    padded = np.zeros(len(inside) + 2, dtype=bool)
    padded[1:-1] = inside
    flips = np.flatnonzero(padded[1:] != padded[:-1])  # alternately the start and the end of a run inside
    starts, stops = flips[::2], flips[1::2]
    return [dense[a:b] for a, b in zip(starts, stops) if (b - a - 1) * spacing >= min_length]


def padded_slices(flat: np.ndarray, starts: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(L, N, 2): the polylines flat[starts[i]:starts[i] + n[i]] (n >= 1), each run on at its last
    point to the longest's N: a zero-length tail leaves every arc length of a line as it was."""
    return flat[starts[:, None] + np.minimum(np.arange(n.max()), n[:, None] - 1)]


def padded_lengths(lines: np.ndarray) -> np.ndarray:
    """(L, N) polyline_lengths of each padded line (padded_slices), the same bits."""
    out = np.zeros(lines.shape[:2])
    vector_lengths(lines[:, 1:] - lines[:, :-1]).cumsum(axis=1, out=out[:, 1:])
    return out


def resample_padded(lines: np.ndarray, n: np.ndarray, lengths: np.ndarray, points: np.ndarray) -> np.ndarray:
    """resample_polyline(line i, points[i]) of every padded line (padded_slices, padded_lengths),
    concatenated ((sum points, 2)), bit for bit: np.interp's arithmetic on each line's own arrays,
    in a few calls for all of them."""
    rows = np.arange(len(lines))
    total = lengths[rows, n - 1]
    starts = points.cumsum() - points
    row = rows.repeat(points)
    t = (np.arange(points.sum()) - starts.repeat(points)) * (total / (points - 1))[row]
    t[starts + points - 1] = total
    # np.interp's search, searchsorted(side="right") - 1 on the line's own (non-decreasing) lengths:
    # the count of vertices at or before t, less one. The padding repeats the last length, which
    # no t exceeds, so counting over it changes only t = total, where the count is capped at n.
    j = np.minimum((lengths[row] <= t[:, None]).sum(1), n[row]) - 1
    at_end = j >= n[row] - 1
    j1 = np.where(at_end, j, j + 1)
    s0, y0 = lengths[row, j], lines[row, j]
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (lines[row, j1] - y0) / (lengths[row, j1] - s0)[:, None]
        out = slope * (t - s0)[:, None] + y0
    exact = at_end | (s0 == t)  # np.interp returns the vertex itself there
    out[exact] = y0[exact]
    flat = total[row] <= 0      # no length: every point is the first vertex
    out[flat] = lines[row[flat], 0]
    return out


def segments_cross(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Whether segments p0-p1 and q0-q1 (broadcast, (..., 2)) properly intersect."""
    def cross(o, a, b):
        return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])
    d1, d2 = cross(q0, q1, p0), cross(q0, q1, p1)
    d3, d4 = cross(p0, p1, q0), cross(p0, p1, q1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def to_frame(points: np.ndarray, origin_xy: np.ndarray, origin_yaw: float) -> np.ndarray:
    """Express world points (..., 2) in the frame at origin_xy with heading origin_yaw."""
    c, s = np.cos(origin_yaw), np.sin(origin_yaw)
    d = points - origin_xy
    out = np.empty(d.shape, np.result_type(d, c))
    out[..., 0] = c * d[..., 0] + s * d[..., 1]
    out[..., 1] = -s * d[..., 0] + c * d[..., 1]
    return out


def from_frame(points: np.ndarray, origin_xy: np.ndarray, origin_yaw: float) -> np.ndarray:
    """The world points of points (..., 2) expressed in the frame at origin_xy, origin_yaw (to_frame's inverse)."""
    c, s = np.cos(origin_yaw), np.sin(origin_yaw)
    return np.stack([c * points[..., 0] - s * points[..., 1], s * points[..., 0] + c * points[..., 1]], -1) + origin_xy


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
