"""From a simulated scene (world frame) to the fixed-shape arrays of one dataset sample (ego frame):
labels, ego status, what the sensor rendered and with which noise scale. The arrays are listed
with shapes and units in world.ARRAYS."""
from __future__ import annotations

import numpy as np

from ..geometry import (NEXT_CORNER, box_corners, box_to_vertices, padded_lengths, padded_slices, resample_padded,
                        to_frame, vector_lengths, wrap_angle)
from .config import WorldConfig
from .roads import MAP_CLASSES
from .scenario import CURRENT, RawScene
from .sensor import (CHANNELS, Raster, draw_noise, element_factor, evidence_weight, noise_scale, occlusion, velocity_channels, visible_sides,
                     worn)

N_POINTS = 20          # vertices per map element / lane centre line
N_HIST, N_FUT = 4, 6
MAX_PHANTOMS = 8
MAX_DRIVABLE, DRIVABLE_POINTS = 8, 128
MAX_STOP_LINES = 8
COMMANDS = ("left", "straight", "right")  # one-hot slots 0..2 of ego status; slot 3 = unknown


def driving_command(future_xy: np.ndarray) -> int:
    """nuScenes rule on the final waypoint: lateral offset to the right >= 2 m -> right,
    <= -2 m -> left, else straight (y points left here, so the offset to the right is -y)."""
    right_offset = -future_xy[-1, 1]
    return 2 if right_offset >= 2 else (0 if right_offset <= -2 else 1)


def _shifted(x: np.ndarray, by: int, axis: int = 0) -> np.ndarray:
    """np.roll(x, by, axis) for by = +-1, without its Python overhead (the same elements)."""
    head, tail = (slice(-1, None), slice(None, -1)) if by == 1 else (slice(1, None), slice(None, 1))
    index = (slice(None),) * (axis % x.ndim)
    return np.concatenate([x[index + (head,)], x[index + (tail,)]], axis)


def _in_bev(cfg, pts, margin=0.0):
    return ((pts[..., 0] >= cfg.bev_x[0] - margin) & (pts[..., 0] <= cfg.bev_x[1] + margin) &
            (pts[..., 1] >= cfg.bev_y[0] - margin) & (pts[..., 1] <= cfg.bev_y[1] + margin))


def _polylines(cfg, groups, origin, yaw0, limits):
    """Clip groups of world polylines (lists of (class, points)) to the BEV in the ego frame,
    resample each part to N_POINTS, and keep each group's `limits[g]` parts nearest the ego: for
    each line, geometry.clip_polyline (spacing 1 m) and resample_polyline, bit for bit, with the
    lines of every group padded to one shape so that each step is one call for all of them."""
    lines = [line for group in groups for line in group]
    if not lines:
        return [[] for _ in groups]
    group_of = np.repeat(np.arange(len(groups)), [len(group) for group in groups])
    sizes = np.array([len(pts) for _, pts in lines])
    starts = sizes.cumsum() - sizes
    world_all = np.concatenate([pts for _, pts in lines])
    local_all = to_frame(world_all, origin, yaw0)                     # all lines in one call
    near_all = _in_bev(cfg, local_all, 3)
    index = np.arange(len(near_all)) - starts.repeat(sizes)      # vertex index within its line
    first_near = np.minimum.reduceat(np.where(near_all, index, len(near_all)), starts)
    last_near = np.maximum.reduceat(np.where(near_all, index, -1), starts)
    # crossings repeat their first corner: kept whole where all of one lies inside the BEV
    whole = (world_all[starts] == world_all[starts + sizes - 1]).all(1) & np.logical_and.reduceat(_in_bev(cfg, local_all), starts)
    lo = np.where(whole, 0, np.maximum(0, first_near - 1))          # else the near stretch and one vertex more
    hi = np.where(whole, sizes, np.minimum(sizes, last_near + 2))
    near_lines = np.flatnonzero(last_near >= 0)
    whole_of, cut_of = near_lines[whole[near_lines]], near_lines[~whole[near_lines]]
    # the parts to resample: whole lines of local_all, and runs of the cut lines densified after it
    flat, part_start, part_size, part_of = [local_all], [starts[whole_of]], [sizes[whole_of]], [whole_of]
    if len(cut_of):
        cut, n = padded_slices(local_all, starts[cut_of] + lo[cut_of], hi[cut_of] - lo[cut_of]), hi[cut_of] - lo[cut_of]
        lengths = padded_lengths(cut)
        counts = np.maximum(2, np.ceil(lengths[np.arange(len(cut)), n - 1] / 1.0).astype(int) + 1)
        dense = resample_padded(cut, n, lengths, counts)              # clip_polyline's densify, 1 m apart
        line = np.arange(len(cut)).repeat(counts)
        inside = ((dense[:, 0] >= cfg.bev_x[0]) & (dense[:, 0] <= cfg.bev_x[1]) &
                  (dense[:, 1] >= cfg.bev_y[0]) & (dense[:, 1] <= cfg.bev_y[1]))
        new_line = np.ones(len(inside) + 1, bool)                     # a run never goes on into the next line
        new_line[1:-1] = line[1:] != line[:-1]
        run_start = np.flatnonzero(inside & (new_line[:-1] | ~_shifted(inside, 1)))
        run_stop = np.flatnonzero(inside & (new_line[1:] | ~_shifted(inside, -1))) + 1
        keep = (run_stop - run_start - 1) * 1.0 >= 2.0                 # clip_polyline's min_length
        flat.append(dense)
        part_start.append(len(local_all) + run_start[keep])
        part_size.append(run_stop[keep] - run_start[keep])
        part_of.append(cut_of[line[run_start[keep]]])
    part_of = np.concatenate(part_of)
    if not len(part_of):
        return [[] for _ in groups]
    parts = _resampled(np.concatenate(flat), np.concatenate(part_start), np.concatenate(part_size)).reshape(-1, N_POINTS, 2)
    order = np.argsort(part_of, kind="stable")                        # line by line, as the lines came
    parts, part_of = parts[order], part_of[order]
    nearest = np.sqrt((parts * parts).sum(-1)).min(1)
    picked = []
    for g, limit in enumerate(limits):
        mine = np.flatnonzero(group_of[part_of] == g)
        picked.append([(lines[part_of[k]][0], parts[k]) for k in mine[np.argsort(nearest[mine], kind="stable")[:limit]]])
    return picked


def _resampled(flat: np.ndarray, starts: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(sum, 2): resample_polyline(flat[start:start + n], N_POINTS) of each line, concatenated."""
    lines = padded_slices(flat, starts, n)
    return resample_padded(lines, n, padded_lengths(lines), np.full(len(n), N_POINTS))


def _ego_status(ego: np.ndarray) -> np.ndarray:
    """(N_HIST, 8): command one-hot (left, straight, right, unknown), vx, vy, ax, ay, each in the
    ego's own frame at that history step."""
    vel = ego[:, 3:4] * np.stack([np.cos(ego[:, 2]), np.sin(ego[:, 2])], 1)   # world velocity per record
    status = np.zeros((N_HIST, 8))
    for k in range(N_HIST):
        fut = to_frame(ego[k + 1:k + 1 + N_FUT, :2], ego[k, :2], ego[k, 2])
        status[k, driving_command(fut)] = 1
        c, s = np.cos(ego[k, 2]), np.sin(ego[k, 2])
        rot = np.array([[c, s], [-s, c]])
        acc = (vel[k] - vel[k - 1]) / 0.5 if k > 0 else (vel[1] - vel[0]) / 0.5
        status[k, 4:6] = rot @ vel[k]
        status[k, 6:8] = rot @ acc
    return status


def _simplify(poly: np.ndarray, limit: int) -> np.ndarray:
    """Drop vertices where the outline runs straight on; keep corners; thin curved runs to fit `limit`."""
    prev, nxt = _shifted(poly, 1) - poly, _shifted(poly, -1) - poly
    turn = np.abs(np.arctan2(prev[:, 0] * nxt[:, 1] - prev[:, 1] * nxt[:, 0], (prev * nxt).sum(1)))
    bend = np.pi - turn                          # 0 where the outline goes straight on
    corner = bend > 0.3
    curved = np.flatnonzero((bend > 1e-3) & ~corner)
    budget = max(1, limit - int(corner.sum()))
    keep = corner.copy()
    keep[curved[::int(np.ceil(len(curved) / budget)) if len(curved) else 1]] = True
    return poly[keep] if keep.sum() >= 3 else poly[:: int(np.ceil(len(poly) / limit))]


def _drivable(polygons, origin, yaw0, reach=80.0):
    out = np.zeros((MAX_DRIVABLE, DRIVABLE_POINTS, 2), np.float32)
    count = np.zeros(MAX_DRIVABLE, np.int16)
    sizes = [len(p) for p in polygons]
    local = to_frame(np.concatenate(polygons), origin, yaw0)             # every polygon in one call
    ranges = vector_lengths(local)
    cuts = np.cumsum(sizes)[:-1]
    near = [(p[r < reach], r[r < reach]) if len(p) > 8 else (p, r)
            for p, r in zip(np.split(local, cuts), np.split(ranges, cuts))]
    near = sorted([(p, r) for p, r in near if len(p) >= 3], key=lambda pr: pr[1].min())  # the nearest first
    polys = [p for p, _ in near[:MAX_DRIVABLE]]
    for k, p in enumerate(polys):
        p = _simplify(p, DRIVABLE_POINTS)
        out[k, :len(p)], out[k, len(p):], count[k] = p, p[-1], len(p)
    return out, count


def observe(raw: RawScene, cfg: WorldConfig, rng: np.random.Generator, stage2: bool) -> dict:
    road, ego = raw.road, raw.ego
    origin, yaw0 = ego[CURRENT, :2], ego[CURRENT, 2]
    A = cfg.max_agents
    sample: dict = {}

    # --- ego -------------------------------------------------------------------------------------
    local_ego = np.concatenate([to_frame(ego[:, :2], origin, yaw0), wrap_angle(ego[:, 2:3] - yaw0)], 1)
    sample["ego_past"] = local_ego[:N_HIST]
    sample["ego_future"] = local_ego[N_HIST:]
    sample["ego_status"] = _ego_status(ego)
    sample["command"] = np.int8(driving_command(local_ego[N_HIST:, :2]))

    # --- agents in range at the current frame ------------------------------------------------------
    poses = np.concatenate([to_frame(raw.agents[..., :2], origin, yaw0), wrap_angle(raw.agents[..., 2:3] - yaw0)], -1)
    speed = raw.agents[:, CURRENT, 3]
    keep = np.flatnonzero(_in_bev(cfg, poses[:, CURRENT, :2]))
    keep = keep[np.argsort(vector_lengths(poses[keep, CURRENT, :2]))][:A]
    n = len(keep)
    boxes = np.concatenate([poses[keep, CURRENT, :2], raw.sizes[keep], poses[keep, CURRENT, 2:3]], 1)
    verts = box_to_vertices(boxes)                                    # (n, 5, 2)
    corners = verts[:, :4]
    sides = visible_sides(corners) if n else np.zeros((0, 4), bool)
    corner_seen = sides | _shifted(sides, 1, axis=1)                   # a corner is seen if an adjacent side is
    # a far side is hidden only behind a body at least 2 pixels wide: a pedestrian is one blob
    wide = raw.sizes[keep, 0] >= 2 * cfg.resolution
    hidden = np.concatenate([~corner_seen & wide[:, None], np.zeros((n, 1), bool)], 1)
    owner = np.repeat(np.arange(n), 5)
    occluded = occlusion(verts.reshape(-1, 2), corners, owner).reshape(n, 5) if cfg.occlusion else np.zeros((n, 5), bool)
    scale = noise_scale(cfg, verts, occluded, hidden, stage2) * element_factor(rng, cfg, n)[:, None, None]
    noisy = verts + draw_noise(rng, scale, cfg.noise_correlation, along_line=False)

    def pad(x, fill=0.0, dtype=np.float32):
        return pad_to(x, A, fill, dtype)
    sample["agent_box"] = pad(boxes)
    sample["agent_velocity"] = pad(speed[keep, None] * np.stack([np.cos(boxes[:, 4]), np.sin(boxes[:, 4])], 1))
    sample["agent_class"] = pad(raw.classes[keep], -1, np.int8)
    sample["agent_track_id"] = pad(rng.permutation(1000)[:n] + 1, -1, np.int32)
    sample["agent_vertices"] = pad(verts)
    sample["agent_noisy"] = pad(noisy)
    sample["agent_scale"] = pad(scale)
    sample["agent_seen"] = pad(~hidden, False, bool)
    sample["agent_occluded"] = pad(occluded, False, bool)
    sample["agent_past"] = pad(poses[keep, :N_HIST])
    sample["agent_future"] = pad(poses[keep, N_HIST:])
    sample["agent_size"] = pad(raw.sizes[keep])

    # --- stop lines and lights ------------------------------------------------------------------
    stops, states, halt = [], [], []            # halt: world-frame stop lines whose light is red or yellow at t
    stop_lanes = [ln for ln in road.lanes if ln.stop_s is not None]
    world_segs = np.array([ln.stop_segment for ln in stop_lanes]).reshape(-1, 2, 2)
    local_segs = to_frame(world_segs, origin, yaw0)                  # every stop line in one call
    for ln, world_seg, seg, seen in zip(stop_lanes, world_segs, local_segs, _in_bev(cfg, local_segs).any(1)):
        if seen and len(stops) < MAX_STOP_LINES:
            state = raw.lights[:, ln.light_group] if ln.light_group >= 0 else np.full(len(raw.lights), -1)
            stops.append(seg)
            states.append(state)
            if state[CURRENT] in (1, 2):
                halt.append((MAP_CLASSES.index("stop_line"), world_seg))
    sample["stop_lines"] = pad_to(np.array(stops).reshape(-1, 2, 2), MAX_STOP_LINES)
    sample["light_state"] = pad_to(np.array(states, np.int8).reshape(-1, len(raw.lights)), MAX_STOP_LINES, -1, np.int8)
    sample["drivable"], sample["drivable_count"] = _drivable(road.drivable, origin, yaw0)

    # --- map: elements of the road, and the stop lines a red or yellow light makes visible --------
    lane_lines = [(k, ln.centre) for k, ln in enumerate(road.lanes)]
    elems, lanes = _polylines(cfg, [list(road.elements()) + halt, lane_lines], origin, yaw0,
                              [cfg.max_map_elements, cfg.max_lanes])
    M = cfg.max_map_elements
    mpts = np.array([p for _, p in elems]).reshape(-1, N_POINTS, 2)
    mcls = np.array([k for k, _ in elems], dtype=np.int8)
    m_occ = (occlusion(mpts.reshape(-1, 2), corners).reshape(mpts.shape[:2]) if cfg.occlusion
             else np.zeros(mpts.shape[:2], bool))
    evidence = worn(rng, len(mpts), N_POINTS, cfg.worn_paint)
    evidence[(mcls == MAP_CLASSES.index("road_boundary")) | (mcls == MAP_CLASSES.index("stop_line"))] = True  # kerbs, lights
    m_scale = noise_scale(cfg, mpts, m_occ, np.zeros_like(m_occ), stage2, ~evidence) * element_factor(rng, cfg, len(mpts))[:, None, None]
    m_noisy = mpts + draw_noise(rng, m_scale, cfg.noise_correlation, along_line=True)
    sample.update(map_points=pad_to(mpts, M), map_class=pad_to(mcls, M, -1, np.int8), map_noisy=pad_to(m_noisy, M),
                  map_scale=pad_to(m_scale, M), map_evidence=pad_to(evidence, M, False, bool),
                  map_occluded=pad_to(m_occ, M, False, bool))
    sample["lane_points"] = pad_to(np.array([p for _, p in lanes]).reshape(-1, N_POINTS, 2), cfg.max_lanes)
    sample["lane_valid"] = pad_to(np.ones(len(lanes), bool), cfg.max_lanes, False, bool)

    # --- artefacts of the stage2 renderer ---------------------------------------------------------
    artefact = np.zeros(n, np.int8)          # 0 none, 1 smeared, 2 duplicated
    phantoms = []                             # (x, y, w, l, yaw, kind): kind 0 phantom, 1 duplicate
    if stage2:
        hit = rng.random(n) < cfg.artefact_rate
        artefact[hit] = rng.integers(1, 3, size=int(hit.sum()))
        for a in np.flatnonzero(artefact == 2):
            shift = rng.uniform(1.5, 3.0) * rng.choice([-1, 1])
            yaw = boxes[a, 4]
            phantoms.append([boxes[a, 0] - np.sin(yaw) * shift, boxes[a, 1] + np.cos(yaw) * shift, *boxes[a, 2:5], 1])
        for _ in range(int(rng.integers(1, cfg.max_phantoms + 1)) if cfg.max_phantoms else 0):
            x, y = rng.uniform(cfg.bev_x[0] + 4, cfg.bev_x[1]), rng.uniform(cfg.bev_y[0], cfg.bev_y[1])
            phantoms.append([x, y, rng.uniform(1.6, 2.2), rng.uniform(3.5, 5.0), rng.uniform(-np.pi, np.pi), 0])
    phantoms = np.array(phantoms[:MAX_PHANTOMS], float).reshape(-1, 6)
    sample["agent_artefact"] = pad(artefact, 0, np.int8)
    sample["phantom_box"] = pad_to(phantoms[:, :5], MAX_PHANTOMS)
    sample["phantom_kind"] = pad_to(phantoms[:, 5].astype(np.int8), MAX_PHANTOMS, -1, np.int8)

    sample["raster"] = _render(rng, cfg, sample, n, poses[keep], raw.classes[keep], mcls, m_noisy, m_scale, phantoms,
                               stage2)
    # drawn last, so every other array is what the world without a velocity sensor drew
    measured = sample["agent_velocity"][:n] + rng.laplace(0.0, cfg.velocity_noise * scale[:, 4])
    sample["agent_velocity_measured"] = pad(measured)
    duplicates = np.flatnonzero(artefact == 2)[:len(phantoms)]
    phantom_velocity = np.zeros((len(phantoms), 2))
    phantom_velocity[:len(duplicates)] = measured[duplicates]   # a duplicate moves as its agent; a phantom stands
    sample["raster"] = np.concatenate([sample["raster"], velocity_channels(  # the last two of CHANNELS
        cfg, np.concatenate([noisy[:, 4], phantoms[:, :2]]), np.concatenate([measured, phantom_velocity]))])
    sample["layout"], sample["event"] = np.int8(raw.layout), np.int8(raw.event)
    return sample


def pad_to(x, size, fill=0.0, dtype=np.float32):
    out = np.full((size,) + np.shape(x)[1:], fill, dtype=dtype)
    out[:len(x)] = x[:size]
    return out


def _render(rng, cfg, sample, n, past_poses, classes, mcls, m_noisy, m_scale, phantoms, stage2) -> np.ndarray:
    """The raster's channels up to the velocity sensor's: every rendered vertex leaves evidence of
    intensity sensor.evidence_weight(its b), linearly interpolated along the segments between
    vertices; map class k goes to channel k."""
    r = Raster(cfg)
    if len(m_noisy):  # all map segments of a class in one call
        weight = evidence_weight(m_scale)
        for c in np.unique(mcls):
            sel = mcls == c
            r.segments(int(c), m_noisy[sel, :-1].reshape(-1, 2), m_noisy[sel, 1:].reshape(-1, 2),
                       weight[sel, :-1].reshape(-1), weight[sel, 1:].reshape(-1))
    scale = sample["agent_scale"][:n]
    corner_w = evidence_weight(scale[:, :4])                        # (n, 4)
    centre_w = evidence_weight(scale[:, 4])
    sizes = sample["agent_size"][:n]
    vulnerable = (classes == 2) | (classes == 3)
    groups = [(base, group, corner_w[group].reshape(-1), corner_w[group][:, NEXT_CORNER].reshape(-1), centre_w[group])
              for group, base in ((~vulnerable, 4), (vulnerable, 8)) if group.any()]
    # past frames: the same noise model around the past true vertices (one draw for all of them)
    past = np.concatenate([past_poses[:, :CURRENT, :2], np.repeat(sizes[:, None], CURRENT, 1), past_poses[:, :CURRENT, 2:3]], -1)
    past_noisy = box_to_vertices(past).transpose(1, 0, 2, 3) + draw_noise(
        rng, np.broadcast_to(scale, (CURRENT,) + scale.shape), cfg.noise_correlation, along_line=False)
    smeared = np.flatnonzero(sample["agent_artefact"][:n] == 1)
    if len(phantoms):
        pc = box_corners(phantoms[:, 0], phantoms[:, 1], phantoms[:, 2], phantoms[:, 3], phantoms[:, 4])
    for t in range(N_HIST):
        v = sample["agent_noisy"][:n] if t == CURRENT else past_noisy[t]
        for base, group, w_from, w_to, w_centre in groups:
            c = v[group, :4]
            r.segments(base + t, c.reshape(-1, 2), c[:, NEXT_CORNER].reshape(-1, 2), w_from, w_to)
            r.points(base + t, v[group, 4], w_centre)
        if stage2:
            vel = sample["agent_velocity"][smeared]
            for lag in (0.3, 0.6, 0.9):  # motion blur: ghost copies along the velocity
                c = v[smeared, :4] - lag * vel[:, None]
                r.segments(4 + t, c.reshape(-1, 2), c[:, NEXT_CORNER].reshape(-1, 2), 0.6)
            if len(phantoms):
                r.segments(4 + t, pc.reshape(-1, 2), pc[:, NEXT_CORNER].reshape(-1, 2), 1.0)
                r.points(4 + t, phantoms[:, :2], 1.0)
    return r.render(CHANNELS.index("velocity_x_t0"))  # the channels before the velocity sensor's
