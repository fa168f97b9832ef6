"""The nine EPDMS sub-metrics of one simulated ego trajectory (REFERENCE.md section 5, after
NAVSIM's PDM scorer): what `epdms.epdms` multiplies and weighs.

The ego trajectory is the tracked states of `simulation.simulate` (rear axle; a nuPlan vehicle,
5.176 x 2.297 m); everything else lives in a `ScoringScene` in the same world frame and on the
same 0.1 s time grid:
    NC   at-fault collisions: 0 with a vehicle, pedestrian or cyclist, 0.5 with a static object;
         the ego is at fault when its front bumper hits, when the other was stopped, or in a
         lateral hit while it straddles lanes or is off the drivable area; a stopped ego or a
         rear hit is not at fault
    DAC  every ego corner on the drivable area at every step
    DDC  the largest progress (m) in any 1 s window made in a lane of the opposite direction:
         < 2 m -> 1, < 6 m -> 0.5, else 0
    TLC  the ego polygon never enters a red-light zone (the start of a lane connector past its
         stop line) while its light is red
    EP   progress along the route over the best progress among proposals that pass the
         multipliers (`ego_progress` here; the caller divides), 1 under 5 m
    TTC  the ego, projected at constant velocity 0, 0.3, 0.6, 0.9 s ahead, never overlaps an agent
         at that time that is ahead of it (any agent not behind it while it straddles lanes or is
         in an intersection); steps where the ego is stopped or the projection runs past the end
         are skipped
    LK   the ego centre never more than 0.5 m from the route's centre line for 20 consecutive
         steps (steps in an intersection are skipped without resetting the count)
    HC   history + simulated trajectory within the comfort limits (accelerations, jerks, yaw rate
         and yaw acceleration)
    EC   the plan and the previous one (0.5 s earlier) agree over their overlap (RMS differences
         of acceleration, jerk, yaw rate and yaw acceleration)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry import box_corners, points_in_any_polygon, polygons_overlap, polyline_lengths, wrap_angle
from .simulation import DT, HEADING, SPEED, X, Y

EGO_LENGTH, EGO_WIDTH = 5.176, 2.297      # m, nuPlan's vehicle
REAR_AXLE_TO_CENTRE = 1.461               # m, from the rear axle forward to the box centre
STOPPED_SPEED = 5e-2                      # m/s: at or below, the ego (or an agent) counts as stopped
STATIC_NC = 0.5                           # NC after an at-fault collision with a static object
DDC_WINDOW, DDC_LIMITS = 10, (2.0, 6.0)   # steps (1 s); oncoming progress (m) for 1 and for 0.5
EP_MIN_PROGRESS = 5.0                     # m: below this best progress, EP is 1
TTC_STEPS = (0, 3, 6, 9)                  # projections, in steps of DT (0, 0.3, 0.6, 0.9 s)
LK_DISTANCE, LK_STEPS = 0.5, 20           # m, consecutive steps
COMFORT = {"lon_accel": (-4.05, 2.40), "lat_accel": (-4.89, 4.89), "jerk": (-8.37, 8.37),
           "lon_jerk": (-4.13, 4.13), "yaw_rate": (-0.95, 0.95), "yaw_accel": (-1.93, 1.93)}
CONSISTENCY = {"accel": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_accel": 0.1}  # RMS limits over the overlap
PLAN_OFFSET = 5                           # steps (0.5 s) between the plan and the previous one
STATIC, VEHICLE, PEDESTRIAN, CYCLIST = 0, 1, 2, 3  # agent kinds


@dataclass
class ScoringScene:
    agent_boxes: np.ndarray               # (A, T, 5) x, y, w, l, yaw at every step
    agent_kind: np.ndarray                # (A,) STATIC, VEHICLE, PEDESTRIAN or CYCLIST
    drivable: list                        # polygons (P, 2) of the drivable area
    lanes: list                           # centre lines (P, 2), in their direction of travel
    route: np.ndarray                     # (R, 2) centre line of the ego's route
    lane_width: float = 3.5
    intersections: list = field(default_factory=list)  # polygons of junction areas
    red_zones: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))  # (Z, 4, 2) quadrilaterals
    red: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))      # (Z, T) light red at each step


def ego_corners(states: np.ndarray) -> np.ndarray:
    """(T, 4, 2) corners (front-left, front-right, rear-right, rear-left) of the ego box."""
    heading = states[:, HEADING]
    cx = states[:, X] + REAR_AXLE_TO_CENTRE * np.cos(heading)
    cy = states[:, Y] + REAR_AXLE_TO_CENTRE * np.sin(heading)
    return box_corners(cx, cy, EGO_WIDTH, EGO_LENGTH, heading)


def _agent_corners(scene: ScoringScene) -> np.ndarray:
    b = scene.agent_boxes
    return box_corners(b[..., 0], b[..., 1], b[..., 2], b[..., 3], b[..., 4])  # (A, T, 4, 2)


def _agent_speeds(scene: ScoringScene, dt: float) -> np.ndarray:
    """(A, T) speeds from the boxes' positions (forward differences, the last step repeated)."""
    xy = scene.agent_boxes[..., :2]
    if xy.shape[1] < 2:
        return np.zeros(xy.shape[:2])
    v = np.linalg.norm(np.diff(xy, axis=1), axis=-1) / dt
    return np.concatenate([v, v[:, -1:]], 1)


def nearest_on_polyline(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each point (N, 2) is nearest the polyline (P, 2): (N,) distance, (N,) segment index k
    and (N,) fraction t along segment k."""
    return _nearest_on_segments(points, line[:-1], np.diff(line, axis=0))


def _nearest_on_segments(points: np.ndarray, a: np.ndarray, seg: np.ndarray):
    """nearest_on_polyline for segments from a (S, 2) along seg (S, 2)."""
    rel = points[:, None] - a                                               # (N, S, 2)
    t = np.clip(np.einsum("nsd,sd->ns", rel, seg) / np.maximum(np.einsum("sd,sd->s", seg, seg), 1e-12), 0, 1)
    off = rel - t[..., None] * seg
    k = np.einsum("nsd,nsd->ns", off, off).argmin(1)
    rows = np.arange(len(points))
    return np.linalg.norm(off[rows, k], axis=-1), k, t[rows, k]


def lane_distances(points: np.ndarray, lines: list, reach: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(N, L) distance of each point to each polyline, and (N, L) the polyline's heading at the
    nearest point (rad). Segments whose bounding box is farther than `reach` from every point are
    skipped (a polyline with none left: distance inf), so distances up to `reach` (and their
    headings) are exact, and larger ones stay larger than `reach`."""
    dist, heading = np.full((len(points), len(lines)), np.inf), np.zeros((len(points), len(lines)))
    low, high = points.min(0) - reach, points.max(0) + reach
    for j, line in enumerate(lines):
        a, seg = line[:-1], np.diff(line, axis=0)
        kept = np.flatnonzero(~((np.maximum(a, line[1:]) < low) | (np.minimum(a, line[1:]) > high)).any(1))
        if not len(kept):
            continue
        dist[:, j], k, _ = _nearest_on_segments(points, a[kept], seg[kept])
        heading[:, j] = np.arctan2(seg[kept[k], 1], seg[kept[k], 0])
    return dist, heading


def _straddles(corners: np.ndarray, scene: ScoringScene) -> np.ndarray:
    """(T,) the ego's corners lie in more than one lane."""
    dist, _ = lane_distances(corners.reshape(-1, 2), scene.lanes, scene.lane_width / 2)
    inside = (dist <= scene.lane_width / 2).reshape(*corners.shape[:2], -1)  # (T, 4, L)
    return inside.any(1).sum(-1) > 1


def no_at_fault_collisions(states, scene, corners, agents, hit, on_drivable, straddling, dt=DT) -> float:
    """NC: 1, or the worst at-fault collision (0 moving agents, 0.5 static objects), each agent
    once; agents (A, T, 4, 2): their corners, hit (A, T): where the ego box overlaps each agent."""
    speeds = _agent_speeds(scene, dt)
    front = np.stack([corners[:, 0], corners[:, 1], corners[:, 1], corners[:, 0]], 1)  # the bumper as a thin polygon
    front_hit = polygons_overlap(front[None], agents)
    score = 1.0
    for a in np.flatnonzero(hit.any(1)):
        t = int(np.flatnonzero(hit[a])[0])                                     # the first contact decides
        if states[t, SPEED] <= STOPPED_SPEED:
            continue                                                           # a stopped ego is hit
        static = scene.agent_kind[a] == STATIC
        if static or speeds[a, t] <= STOPPED_SPEED or front_hit[a, t]:
            at_fault = True                                                    # stopped track, front bumper
        else:
            rear = np.stack([corners[t, 2], corners[t, 3], corners[t, 3], corners[t, 2]])
            lateral = not polygons_overlap(rear, agents[a, t])                  # a rear hit is the other's fault
            at_fault = lateral and (straddling[t] or not on_drivable[t])
        if at_fault:
            score = min(score, STATIC_NC if static else 0.0)
    return score


def driving_direction_compliance(states: np.ndarray, scene: ScoringScene) -> float:
    """DDC from the progress made while the ego centre is only in lanes of the opposite direction."""
    centre = ego_corners(states).mean(1)
    dist, heading = lane_distances(centre, scene.lanes, scene.lane_width / 2)
    inside = dist <= scene.lane_width / 2
    along = np.abs(wrap_angle(heading - states[:, HEADING, None])) < np.pi / 2
    oncoming = (inside & ~along).any(1) & ~(inside & along).any(1)                # (T,)
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(centre, axis=0), axis=1)])
    progress = np.convolve(step * oncoming, np.ones(DDC_WINDOW))[:len(step)]   # over the last 1 s
    worst = progress.max() if len(progress) else 0.0
    return 1.0 if worst < DDC_LIMITS[0] else (0.5 if worst < DDC_LIMITS[1] else 0.0)


def traffic_light_compliance(corners: np.ndarray, scene: ScoringScene) -> float:
    if not len(scene.red_zones):
        return 1.0
    inside = polygons_overlap(corners[None], scene.red_zones[:, None])          # (Z, T)
    return 0.0 if (inside & scene.red.astype(bool)).any() else 1.0


def ego_progress(states: np.ndarray, route: np.ndarray) -> float:
    """Metres the ego advanced along the route (its projection onto the route line), at least 0."""
    s = polyline_lengths(route)
    _, k, t = nearest_on_polyline(states[[0, -1], :2], route)
    start, end = s[k] + t * (s[k + 1] - s[k])
    return max(float(end - start), 0.0)


def ego_progress_ratio(progress: float, best_progress: float) -> float:
    """EP from this proposal's progress and the best among the proposals passing the multipliers."""
    return 1.0 if best_progress < EP_MIN_PROGRESS else float(np.clip(progress / best_progress, 0.0, 1.0))


def time_to_collision_within_bound(states, scene, agents, hit, straddling, in_intersection) -> float:
    """TTC; an agent the ego has already touched (hit (A, T)) is NC's business, not TTC's. Every
    step and projection at once: (step t, projection k) counts where the ego moves and t + k is
    within the trajectory."""
    T = len(states)
    touched = np.cumsum(hit, axis=1) > 0                                         # (A, T)
    steps, ks = np.meshgrid(np.arange(T), np.array(TTC_STEPS), indexing="ij")    # (T, K)
    valid = (steps + ks < T) & (states[:, SPEED] > STOPPED_SPEED)[:, None]
    t, k = steps[valid], ks[valid]                                               # (P,) pairs
    if not len(t):
        return 1.0
    heading = np.stack([np.cos(states[t, HEADING]), np.sin(states[t, HEADING])], 1)
    projected = states[t].copy()
    projected[:, [X, Y]] += heading * (states[t, SPEED] * k * DT)[:, None]
    ego = ego_corners(projected)                                                 # (P, 4, 2)
    ahead = ((scene.agent_boxes[:, t + k, :2] - ego.mean(1)) * heading).sum(-1)  # (A, P) along the heading
    lenient = (straddling | in_intersection)[t]
    counted = ahead > np.where(lenient, -EGO_LENGTH / 2, 0.0)                    # not behind / ahead
    overlap = polygons_overlap(ego[None], agents[:, t + k])                      # (A, P)
    return 0.0 if (overlap & counted & ~touched[:, t]).any() else 1.0


def lane_keeping(states: np.ndarray, scene: ScoringScene, in_intersection: np.ndarray) -> float:
    centre = ego_corners(states).mean(1)
    far = lane_distances(centre, [scene.route], LK_DISTANCE)[0][:, 0] > LK_DISTANCE
    run = 0
    for t in range(len(states)):
        if in_intersection[t]:
            continue
        run = run + 1 if far[t] else 0
        if run >= LK_STEPS:
            return 0.0
    return 1.0


def motion_signals(states: np.ndarray, dt: float = DT) -> dict:
    """Per-step longitudinal and lateral acceleration, jerk, longitudinal jerk, yaw rate and yaw
    acceleration of a state sequence (finite differences of the speeds and headings)."""
    speed = states[:, SPEED]
    yaw_rate = np.gradient(np.unwrap(states[:, HEADING]), dt)
    lon_accel = np.gradient(speed, dt)
    lat_accel = speed * yaw_rate
    jerk = np.gradient(np.hypot(lon_accel, lat_accel), dt)
    return {"lon_accel": lon_accel, "lat_accel": lat_accel, "jerk": jerk, "lon_jerk": np.gradient(lon_accel, dt),
            "yaw_rate": yaw_rate, "yaw_accel": np.gradient(yaw_rate, dt), "accel": lon_accel}


def history_comfort(states: np.ndarray, history: np.ndarray | None = None) -> float:
    """HC over the history states (H, 6) followed by the simulated ones."""
    full = states if history is None else np.concatenate([history, states])
    signals = motion_signals(full)
    return float(all(((lo <= signals[k]) & (signals[k] <= hi)).all() for k, (lo, hi) in COMFORT.items()))


def extended_comfort(states: np.ndarray, previous: np.ndarray | None) -> float:
    """EC: this plan's tracked states against those of the plan made PLAN_OFFSET steps earlier,
    over the overlap (1 without a previous plan)."""
    if previous is None:
        return 1.0
    n = min(len(states), len(previous) - PLAN_OFFSET)
    now, before = motion_signals(states[:n]), motion_signals(previous[PLAN_OFFSET:PLAN_OFFSET + n])
    return float(all(np.sqrt(np.mean((now[k] - before[k]) ** 2)) <= limit for k, limit in CONSISTENCY.items()))


def sub_metrics(states: np.ndarray, scene: ScoringScene, best_progress: float | None = None,
                history: np.ndarray | None = None, previous: np.ndarray | None = None) -> dict:
    """The nine sub-metrics (epdms.SUB_METRICS) of tracked ego states (T, 6) in the scene;
    best_progress: the best route progress among the proposals that pass the multipliers
    (default this one's own), history: the states before the plan, previous: the tracked states
    of the plan made 0.5 s earlier."""
    corners = ego_corners(states)
    on_drivable = points_in_any_polygon(corners.reshape(-1, 2), scene.drivable).reshape(-1, 4).all(1)
    straddling = _straddles(corners, scene)
    centre = corners.mean(1)
    in_intersection = (points_in_any_polygon(centre, scene.intersections) if scene.intersections
                       else np.zeros(len(states), bool))
    progress = ego_progress(states, scene.route)
    agents = _agent_corners(scene)                                              # (A, T, 4, 2)
    hit = polygons_overlap(corners[None], agents)                              # (A, T)
    return {"NC": no_at_fault_collisions(states, scene, corners, agents, hit, on_drivable, straddling),
            "DAC": float(on_drivable.all()),
            "DDC": driving_direction_compliance(states, scene),
            "TLC": traffic_light_compliance(corners, scene),
            "EP": ego_progress_ratio(progress, progress if best_progress is None else best_progress),
            "TTC": time_to_collision_within_bound(states, scene, agents, hit, straddling, in_intersection),
            "LK": lane_keeping(states, scene, in_intersection),
            "HC": history_comfort(states, history),
            "EC": extended_comfort(states, previous)}
