"""Traffic of the synthetic world: vehicles on a kinematic bicycle model tracking their paths with
pure pursuit, speed from the intelligent driver model (IDM) towards the nearest obstacle in their
corridor, red lights and scripted events; pedestrians walking straight. The ego (vehicle 0) is the
expert: the same driver, but it sees the ground truth, including where every agent is heading.

All vehicles are simulated together, by default from t = -1.5 s to t = +3 s; states are recorded
at 2 Hz, so record 3 is the current frame, records 0..3 the history, 4..9 the future (a longer
timeline, as the two-stage benchmark's 4 s plans need, is a parameter of `simulate`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import polyline_lengths, vector_lengths

DT = 0.5                  # simulation step (s)
RECORD_EVERY = 1          # record every step: 2 Hz
N_RECORDS = 10            # 4 history (incl. current) + 6 future
T_START = -1.5            # time of the first record (s)
PATH_STEP = 1.0           # metres between path points
CORRIDOR_STRIDE = 2       # path points skipped when looking for obstacles
LOOK_AHEAD_POINTS = 35    # obstacle search window along the path (x stride x step = 70 m)
PATH_KEEP = 180           # path points kept per vehicle: 4.5 s at 15 m/s + the 70 m obstacle window
YELLOW_TIME = 2.0         # a light stays yellow this long before red
CLASS_SIZE = {            # (width, length) ranges in metres
    "car": ((1.7, 2.0), (4.0, 4.9)), "truck": ((2.3, 2.6), (6.5, 9.0)),
    "cyclist": ((0.6, 0.8), (1.6, 1.9)), "pedestrian": ((0.5, 0.8), (0.5, 0.8)),
    "obstacle": ((0.5, 1.2), (0.5, 1.5)),
}


@dataclass
class Vehicle:
    path: np.ndarray          # (P, 2) points PATH_STEP apart
    s: float                  # start position along the path (m)
    v: float                  # start speed (m/s)
    v_des: float              # desired speed (m/s)
    width: float
    length: float
    cls: str = "car"
    stop_s: float = np.inf    # stop line on the path (m), inf if none
    light_group: int = -1     # group of that stop line's light, -1 = none
    brake_at: float = np.inf  # scripted hard braking from this time (s)
    brake_decel: float = 0.0
    start_offset: float = 0.0  # lateral offset (m, to the left) from the path at the start
    start_yaw: float = 0.0     # heading error (rad) at the start


@dataclass
class Walker:
    start: np.ndarray         # (2,) position at the start of the simulation
    velocity: np.ndarray      # (2,) m/s once walking
    walk_from: float          # time (s) the walker starts moving
    width: float
    length: float


def build_path(centres: list[np.ndarray], extend: float = 200.0) -> np.ndarray:
    """Concatenate lane centre lines, extend straight past the end, resample PATH_STEP apart."""
    pts = np.concatenate([c if k == 0 else c[1:] for k, c in enumerate(centres)])
    d = pts[-1] - pts[-2]
    pts = np.concatenate([pts, [pts[-1] + d / np.linalg.norm(d) * extend]])
    s = polyline_lengths(pts)
    t = np.arange(0.0, s[-1], PATH_STEP)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=1)


def lane_change_path(path_a: np.ndarray, path_b: np.ndarray, s_start: float, length: float) -> np.ndarray:
    """Path that follows path_a, moves onto path_b over `length` metres from s_start, then follows b."""
    i0 = int(s_start / PATH_STEP)
    i1 = min(len(path_a) - 1, i0 + max(2, int(length / PATH_STEP)))
    d = vector_lengths(path_a[i0:i1 + 1, None, :] - path_b[None, :, :])
    nearest = path_b[d.argmin(axis=1)]
    u = np.linspace(0, 1, i1 - i0 + 1)[:, None]
    w = 0.5 - 0.5 * np.cos(np.pi * u)
    blend = (1 - w) * path_a[i0:i1 + 1] + w * nearest
    rest = path_b[d[-1].argmin() + 1:]
    return build_path([np.concatenate([path_a[:i0], blend, rest])], extend=0.0) if len(rest) > 1 else path_a


def _curvature(paths: np.ndarray) -> np.ndarray:
    """|d heading / d s| (..., P) of paths (..., P, 2) sampled PATH_STEP apart."""
    tangent = np.gradient(paths, axis=-2)
    heading = np.unwrap(np.arctan2(tangent[..., 1], tangent[..., 0]))
    return np.abs(np.gradient(heading, axis=-1)) / PATH_STEP


def _bounded(x, lo, hi):
    """np.clip without its Python overhead (this loop runs on arrays of a few dozen elements)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass
class Traffic:
    """What one scene's run starts from."""
    vehicles: list            # Vehicle, the ego first
    walkers: list             # Walker
    lights: np.ndarray        # (G,) each light group's state at the start: 0 green, 1 yellow, 2 red
    light_change: float       # s: group 0 turns yellow then, red YELLOW_TIME later (inf: never)


class _Layout:
    """Where each scene's vehicles, walkers and obstacles sit in the arrays of a batch of scenes,
    and the (vehicle, obstacle) pairs of the corridor test: every vehicle against every obstacle of
    its own scene (its vehicles, then its walkers, in order), vehicle-major."""

    def __init__(self, traffics: list[Traffic]):
        n_veh = np.array([len(tr.vehicles) for tr in traffics])
        n_walk = np.array([len(tr.walkers) for tr in traffics])
        self.veh_start = np.cumsum(n_veh) - n_veh                 # each scene's ego
        self.walk_start = walk_start = np.cumsum(n_walk) - n_walk
        n_obs = n_veh + n_walk
        self.obs_start = np.cumsum(n_obs) - n_obs
        n = int(n_veh.sum())
        # obstacle i is row source[i] of concat([vehicle rows, walker rows])
        self.source = np.concatenate([np.concatenate([v0 + np.arange(nv), n + w0 + np.arange(nw)])
                                      for v0, nv, w0, nw in zip(self.veh_start, n_veh, walk_start, n_walk)]).astype(int)
        self.pair_vehicle = np.concatenate([np.repeat(v0 + np.arange(nv), no)
                                            for v0, nv, no in zip(self.veh_start, n_veh, n_obs)]).astype(int)
        self.pair_obstacle = np.concatenate([np.tile(o0 + np.arange(no), nv)
                                             for o0, nv, no in zip(self.obs_start, n_veh, n_obs)]).astype(int)
        own = np.repeat(self.obs_start, n_veh) + (np.arange(n) - np.repeat(self.veh_start, n_veh))
        self.pair_self = self.pair_obstacle == own[self.pair_vehicle]
        self.pair_start = np.repeat(n_obs, n_veh).cumsum() - np.repeat(n_obs, n_veh)  # each vehicle's first pair
        self.scene_of_vehicle = np.repeat(np.arange(len(traffics)), n_veh)
        self.n_veh, self.n_walk, self.n_obs = n_veh, n_walk, n_obs


def simulate(traffics: list[Traffic], expert_margin: float = 0.8, n_records: int = N_RECORDS,
             t_start: float = T_START, ego_scripts: list | None = None) -> list[tuple]:
    """Run the world of each scene, all scenes in one batch (they never interact), from t_start for
    n_records records. For each scene: records (n_records, V, 4) = (x, y, yaw, v) of its vehicles,
    (n_records, W, 4) of its walkers, and its light states (n_records, G). ego_scripts: per scene
    None or (n_records, 4) x, y, yaw, v the ego is put at in each record (NaN rows: it drives
    itself there); the other vehicles react to it as to any vehicle."""
    lay = _Layout(traffics)
    vehicles = [v for tr in traffics for v in tr.vehicles]
    walkers = [w for tr in traffics for w in tr.walkers]
    N, W = len(vehicles), len(walkers)
    rows = np.arange(N)
    # only the stretch of each path a vehicle can reach in the simulated time (plus look-ahead) matters
    first = np.array([max(0, int(v.s / PATH_STEP) - 5) for v in vehicles])
    keep = PATH_KEEP + int(np.ceil(max(0, n_records - N_RECORDS) * DT * 15.0))  # a longer run reaches further
    cut = [v.path[f:f + keep] for v, f in zip(vehicles, first)]
    lengths = np.array([len(c) for c in cut])
    P = np.maximum.reduceat(lengths, lay.veh_start)[lay.scene_of_vehicle]  # each scene's longest stretch
    longest = lengths.max()
    paths = np.stack([np.concatenate([c, np.repeat(c[-1:], longest - len(c), 0)]) for c in cut])
    curv = np.zeros(paths.shape[:2])
    for n in np.unique(lengths):  # paths of one length at a time: each path's own ends count
        same = np.flatnonzero(lengths == n)
        curv[same, :n] = _curvature(paths[same, :n])
    s = np.array([v.s for v in vehicles]) - first * PATH_STEP
    idx = _bounded((s / PATH_STEP).astype(int), 0, P - 2)
    xy = paths[rows, idx].copy()
    tangent = paths[rows, idx + 1] - paths[rows, idx]
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
    offsets = np.array([x.start_offset for x in vehicles])
    xy += offsets[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    yaw = yaw + np.array([x.start_yaw for x in vehicles])
    v = np.array([x.v for x in vehicles], float)
    v_des = np.array([x.v_des for x in vehicles])
    width = np.array([x.width for x in vehicles])
    length = np.array([x.length for x in vehicles])
    wheelbase = 0.6 * length
    stop_s = np.array([x.stop_s for x in vehicles]) - first * PATH_STEP
    brake_at = np.array([x.brake_at for x in vehicles])
    brake_decel = np.array([x.brake_decel for x in vehicles])
    w_start = np.array([w.start for w in walkers]).reshape(W, 2)
    w_vel = np.array([w.velocity for w in walkers]).reshape(W, 2)
    w_from = np.array([w.walk_from for w in walkers])
    w_width = np.array([w.width for w in walkers])
    obs_half_w = (np.concatenate([width, w_width]) / 2)[lay.source]
    obs_half_l = np.concatenate([length / 2, w_width / 2])[lay.source]
    corridor_half_w = width / 2 + 0.35
    ego = lay.veh_start
    expert_half_w = width[ego] / 2 + expert_margin
    window = np.arange(LOOK_AHEAD_POINTS) * CORRIDOR_STRIDE
    near_points, bend_points = np.arange(-2, 6), np.arange(0, 25, 2)
    taus = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0])

    # walkers and lights do not react: their whole run at once
    n_steps = (n_records - 1) * RECORD_EVERY
    times = t_start + np.arange(n_steps + 1) * DT
    walking = times[:, None] >= w_from                                           # (steps, W)
    w_xy_all = w_start + w_vel * np.maximum(times[:, None] - w_from, 0)[..., None]
    w_vel_all = w_vel * walking[..., None]
    states = [np.array([light_states(tr.lights, tr.light_change, t) for t in times], np.int8).reshape(len(times), -1)
              for tr in traffics]
    light = np.concatenate([_vehicle_lights(tr, st) for tr, st in zip(traffics, states)], 1)  # (steps, N)
    red, yellow = light == 2, light == 1
    script = None   # (steps, N, 4) where the scripted egos are put, NaN elsewhere; None: nobody is scripted
    if ego_scripts is not None and any(s is not None for s in ego_scripts):
        script = np.full((n_steps + 1, N, 4), np.nan)
        for e, ego_script in zip(ego, ego_scripts):
            if ego_script is not None:
                script[::RECORD_EVERY, e] = ego_script
    rec_v = np.zeros((n_records, N, 4))
    for step, t in enumerate(times.tolist()):
        if script is not None:
            put = np.flatnonzero(np.isfinite(script[step, :, 0]))
            xy[put], yaw[put], v[put] = script[step, put, :2], script[step, put, 2], script[step, put, 3]
        if step % RECORD_EVERY == 0:
            k = step // RECORD_EVERY
            rec_v[k, :, 0], rec_v[k, :, 1], rec_v[k, :, 2], rec_v[k, :, 3] = xy[:, 0], xy[:, 1], yaw, v
        if step == n_steps:
            break
        # progress along the own path: nearest point in a small window around the last one
        local = _bounded(idx[:, None] + near_points, 0, (P - 1)[:, None])
        rel = paths[rows[:, None], local] - xy[:, None]
        idx = np.minimum(local[rows, (rel * rel).sum(-1).argmin(1)], P - 2)
        s = idx * PATH_STEP
        # obstacles: every vehicle and walker now; for the expert also where agents are heading
        heading = np.stack([np.cos(yaw), np.sin(yaw)], 1)
        vel = heading * v[:, None]
        obs_xy = np.concatenate([xy, w_xy_all[step]])[lay.source]
        obs_vel = np.concatenate([vel, w_vel_all[step]])[lay.source]
        win = np.minimum(idx[:, None] + window, (P - 1)[:, None])     # (N, K)
        win_pts = paths[rows[:, None], win]                            # (N, K, 2)
        # each window's bounding box (N, 2) (one column at a time: a min over the middle axis of
        # (N, K, 2) is fifteen times slower)
        box = (np.stack([win_pts[..., 0].min(1), win_pts[..., 1].min(1)], 1),
               np.stack([win_pts[..., 0].max(1), win_pts[..., 1].max(1)], 1))
        gap, lead_v = _corridor_gaps(lay, win_pts, box, win, s, obs_xy, obs_vel, obs_half_w, obs_half_l,
                                     corridor_half_w, length / 2)
        g_pred = _anticipated_gaps(lay, win_pts, box, win, s, xy, heading, v, obs_xy, obs_vel, obs_half_w, obs_half_l,
                                   expert_half_w, length[ego] / 2, taus)
        closer = g_pred < gap[ego]
        gap[ego[closer]], lead_v[ego[closer]] = g_pred[closer], 0.0
        # lights: red, or yellow and still able to stop comfortably, act as a stopped obstacle
        ahead = stop_s - s - length / 2
        stop = (ahead > -0.5) & (red[step] | (yellow[step] & (ahead > v ** 2 / (2 * 3.0))))
        stop_gap = np.where(stop, np.maximum(ahead, 0.05), np.inf)
        lead_v = np.where(stop_gap < gap, 0.0, lead_v)
        gap = np.minimum(gap, stop_gap)
        # desired speed, slower where the path bends ahead (lateral acceleration <= 2 m/s^2)
        kappa = curv[rows[:, None], np.minimum(idx[:, None] + bend_points, (P - 1)[:, None])].max(1)
        v_goal = np.minimum(v_des, np.sqrt(2.0 / np.maximum(kappa, 1e-4)))
        acc = idm(v, v_goal, gap, v - lead_v)
        acc = np.where(t >= brake_at, -brake_decel, acc)
        # pure pursuit on the path, kinematic bicycle step
        ld = np.maximum(4.0, 0.9 * v)
        target = paths[rows, np.minimum(idx + np.round(ld / PATH_STEP).astype(int), P - 1)]
        rel = target - xy
        alpha = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
        steer = _bounded(np.arctan2(2 * wheelbase * np.sin(alpha), ld), -0.6, 0.6)
        xy = xy + heading * (v * DT)[:, None]
        yaw = yaw + v / wheelbase * np.tan(steer) * DT
        v = np.maximum(v + acc * DT, 0.0)

    rec_w = np.zeros((n_records, W, 4))
    rec_w[:, :, :2] = w_xy_all[::RECORD_EVERY]
    rec_w[:, :, 2] = np.arctan2(w_vel[:, 1], w_vel[:, 0])
    rec_w[:, :, 3] = np.where(walking[::RECORD_EVERY], vector_lengths(w_vel), 0)
    return [(rec_v[:, v0:v0 + nv], rec_w[:, w0:w0 + nw], st[::RECORD_EVERY])
            for v0, nv, w0, nw, st in zip(lay.veh_start, lay.n_veh, lay.walk_start, lay.n_walk, states)]


def _vehicle_lights(traffic: Traffic, states: np.ndarray) -> np.ndarray:
    """(steps, V) the state of each vehicle's light at every step (0 where it has none)."""
    group = np.array([x.light_group for x in traffic.vehicles])
    if not len(traffic.lights):
        return np.zeros((len(states), len(group)), int)
    return np.where(group >= 0, states[:, np.maximum(group, 0)], 0)


def _corridor_gaps(lay, win_pts, box, win, s, obs_xy, obs_vel, obs_half_w, obs_half_l, half_width, half_length):
    """Gap (m) along each vehicle's path to the nearest obstacle of its scene inside its corridor,
    and that obstacle's speed along the path. win_pts (N, K, 2) are path points ahead of each vehicle,
    box their (lower, upper) corners (N, 2) each."""
    pv, po = lay.pair_vehicle, lay.pair_obstacle
    reach = half_width[pv] + obs_half_w[po]
    near, k_near, distance = _nearest_window_points(win_pts, box, pv, obs_xy[po], reach, ~lay.pair_self)
    pn, on = pv[near], po[near]
    k = np.zeros(len(pv), int)
    k[near] = k_near
    along = win[pn, k_near] * PATH_STEP - s[pn]
    inside = (distance < reach[near]) & (along > 0)
    gaps = np.full(len(pv), np.inf)
    gaps[near[inside]] = along[inside] - half_length[pn[inside]] - obs_half_l[on[inside]]
    return _nearest_in_corridor(lay, gaps, k, win_pts, obs_vel)


def _nearest_window_points(win_pts, box, owner, pts, reach, consider=None):
    """For points pts (M, 2), each against the window win_pts[owner] (M, K, 2) of its vehicle:
    (near, k, distance): the points (indices) that can lie within `reach` (M,) of the window (and
    are among `consider`, a mask, where given), each one's nearest window point and its distance.
    A point is measured against the K window points only if it is within reach of the window's
    bounding box (box: (lower, upper) corners (N, 2)): the box's distance is, rounding included,
    at most that of any of its points, so the points left out are exactly those that are not."""
    outside_box = np.maximum(np.maximum(box[0][owner] - pts, pts - box[1][owner]), 0.0)
    close = vector_lengths(outside_box) < reach
    near = np.flatnonzero(close if consider is None else close & consider)
    on = owner[near]
    dx = win_pts[on, :, 0] - pts[near, 0, None]
    dy = win_pts[on, :, 1] - pts[near, 1, None]
    d2 = dx * dx + dy * dy                                                     # (near, K)
    k = d2.argmin(axis=1)
    return near, k, np.sqrt(d2[np.arange(len(near)), k])


def _nearest_in_corridor(lay, gaps, k, win_pts, obs_vel):
    """(gap, lead speed) of each vehicle from the gaps (pairs,) of its pairs (inf: not in its
    corridor) and the window point k (pairs,) nearest to each pair's obstacle."""
    pv, po = lay.pair_vehicle, lay.pair_obstacle
    gap = np.minimum.reduceat(gaps, lay.pair_start)
    # the first obstacle (in order) at that gap, as argmin over a scene's obstacles would pick
    j = np.minimum.reduceat(np.where(gaps == gap[pv], np.arange(len(gaps)), len(gaps)), lay.pair_start)
    rows = np.arange(len(win_pts))
    kj = np.minimum(k[j], win_pts.shape[1] - 2)
    tangent = win_pts[rows, kj + 1] - win_pts[rows, kj]
    tangent /= np.maximum(vector_lengths(tangent), 1e-9)[:, None]
    lead_v = np.maximum((obs_vel[po[j]] * tangent).sum(1), 0.0)
    return np.maximum(gap, 0.05), np.where(np.isfinite(gap), lead_v, 0.0)


def _anticipated_gaps(lay, win_pts, box, win, s, xy, heading, v, obs_xy, obs_vel, obs_half_w, obs_half_l,
                      half_width, half_length, taus) -> np.ndarray:
    """(scenes,) the expert's gap along its path to where the other agents of its scene will be
    within 3 s (those not behind it), as static points within a reach growing with tau; only the
    nearest gap counts, so the order of the (agent, tau) points does not matter."""
    ego = lay.veh_start
    watched = []
    for e, o0, no in zip(ego, lay.obs_start, lay.n_obs):  # per scene: the product as the one-scene code took it
        others = o0 + 1 + np.arange(no - 1)
        watched.append(others[((obs_xy[others] - xy[e]) @ heading[e]) > 0])
    scene = np.repeat(np.arange(len(ego)), [len(w) * len(taus) for w in watched])  # of each point
    watched = np.concatenate(watched).astype(int)
    pts = (obs_xy[watched, None] + taus[:, None] * obs_vel[watched, None]).reshape(-1, 2)
    reach = (np.maximum(v[ego], 4.0)[:, None] * (taus + 1.0) + 6.0)[scene, np.tile(np.arange(len(taus)), len(watched))]
    e = ego[scene]
    touch = half_width[scene] + obs_half_w[watched].repeat(len(taus))
    near, k, distance = _nearest_window_points(win_pts, box, e, pts, touch)
    en = e[near]
    along = win[en, k] * PATH_STEP - s[en]
    inside = (distance < touch[near]) & (along > 0) & (along < reach[near])
    hit = near[inside]
    nearest = np.full(len(ego), np.inf)
    np.minimum.at(nearest, scene[hit], along[inside] - half_length[scene[hit]] - obs_half_l[watched].repeat(len(taus))[hit])
    return np.maximum(nearest, 0.05)


def idm(v, v_goal, gap, closing, a_max=1.5, b_comf=2.5, headway=1.2, s0=2.5):
    """Intelligent driver model acceleration (m/s^2), limited to [-8, a_max]."""
    s_star = s0 + v * headway + v * closing / (2 * np.sqrt(a_max * b_comf))
    free = 1 - (v / np.maximum(v_goal, 0.1)) ** 4
    acc = a_max * (free - (np.maximum(s_star, 0) / gap) ** 2)
    return np.clip(acc, -8.0, a_max)


def light_states(initial: np.ndarray, change_at: float, t: float) -> np.ndarray:
    """States of the light groups at time t: group 0 goes green -> yellow at change_at -> red;
    group 1 is red until group 0 is red, then green."""
    state = np.array(initial, dtype=np.int8)
    if len(state) and initial[0] == 0 and t >= change_at:
        state[0] = 1 if t < change_at + YELLOW_TIME else 2
        if len(state) > 1 and state[0] == 2:
            state[1] = 0
    return state
