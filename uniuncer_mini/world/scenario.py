"""One scene of the world: a road layout, the ego's route, agents, events, simulated together.

The expert is resampled until its future neither collides with a ground-truth agent (the
metric's ego box) nor leaves the drivable area, so the expert is a valid target for every scene.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import ego_box_corners, points_in_any_polygon, to_frame, trajectory_collisions, vector_lengths
from .config import LAYOUTS, WorldConfig
from .roads import BUILDERS, LANE_WIDTH, RoadMap
from .traffic import (CLASS_SIZE, DT, N_RECORDS, PATH_STEP, Traffic, Vehicle, Walker, build_path, lane_change_path,
                      simulate)

CURRENT = 3               # index of the current frame among the records (history = CURRENT + 1 records)
EVENTS = ("none", "brake", "cut_in", "pedestrian", "light")
AGENT_CLASSES = ("car", "truck", "cyclist", "pedestrian", "obstacle")
MAX_ATTEMPTS = 30


@dataclass
class RawScene:
    road: RoadMap
    layout: int
    event: int
    ego: np.ndarray          # (10, 4) x, y, yaw, v of the expert, world frame
    agents: np.ndarray       # (A, 10, 4)
    sizes: np.ndarray        # (A, 2) width, length
    classes: np.ndarray      # (A,) index into AGENT_CLASSES
    lights: np.ndarray       # (10, G) light states
    attempts: int
    route: np.ndarray        # (P, 2) the expert's path (its route's centre lines, any lane change), world frame
    traffic: Traffic         # what was simulated (traffic.simulate runs it again, e.g. with the ego scripted)
    current: int = CURRENT   # index of the frame at t = 0 (more history records: a longer timeline)
    ego_script: np.ndarray | None = None  # (records, 4) where the ego was put (NaN: it drove itself), if anywhere


def _route(road: RoadMap, lane: int, rng, depth: int = 4) -> list[int]:
    route = [lane]
    for _ in range(depth):
        nxt = road.lanes[route[-1]].successors
        if not nxt:
            break
        route.append(int(nxt[rng.integers(len(nxt))]))
    return route


def _point_s(path: np.ndarray, point: np.ndarray) -> float:
    return float(np.argmin(vector_lengths(path - point)) * PATH_STEP)


def _pick(rng, options):
    """rng.choice(options): the same draw from the same stream (one integers() call), without
    Generator.choice's argument checks, which cost ten times the draw."""
    return options[rng.integers(len(options))]


VEHICLE_CLASSES = ("car", "truck", "cyclist")
VEHICLE_CDF = np.cumsum([0.75, 0.13, 0.12])
VEHICLE_CDF /= VEHICLE_CDF[-1]  # as Generator.choice(..., p=[0.75, 0.13, 0.12]) normalises its cumulative sum


def _vehicle_class(rng) -> str:
    """rng.choice(VEHICLE_CLASSES, p=[0.75, 0.13, 0.12]) as Generator.choice draws it: one random()
    against the normalised cumulative sum."""
    return VEHICLE_CLASSES[int(VEHICLE_CDF.searchsorted(rng.random(), side="right"))]


def _size(cls: str, rng) -> tuple[float, float]:
    (w0, w1), (l0, l1) = CLASS_SIZE[cls]
    return float(rng.uniform(w0, w1)), float(rng.uniform(l0, l1))


def _vehicle(path, s, cls, rng, v_des):
    w, l = _size(cls, rng)
    return Vehicle(path=path, s=s, v=v_des * float(rng.uniform(0.75, 1.0)), v_des=v_des, width=w, length=l, cls=cls)


def _stop_on_path(road: RoadMap, route: list[int], veh: Vehicle):
    """Put the first stop line of the route (if any, and ahead of the vehicle) on the vehicle."""
    offset = 0.0
    for lane_id in route:
        lane = road.lanes[lane_id]
        if lane.stop_s is not None and offset + lane.stop_s > veh.s:
            veh.stop_s, veh.light_group = offset + lane.stop_s, lane.light_group
            return
        offset += lane.arc_length[-1]


@dataclass
class _Draft:
    """A scene before its traffic ran: everything drawn from its random stream."""
    road: RoadMap
    layout: int
    event: str
    traffic: Traffic
    n_walkers: int            # walkers (pedestrians) before the static obstacles among traffic.walkers


def build_scene(cfg: WorldConfig, rng: np.random.Generator, split: str = "stage1") -> RawScene:
    return build_scenes(cfg, [rng], split)[0]


def build_scenes(cfg: WorldConfig, rngs: list, split: str = "stage1", history: int = CURRENT + 1,
                 future: int = N_RECORDS - CURRENT - 1) -> list[RawScene]:
    """One scene per random stream, recorded at 2 Hz: `history` records up to t = 0 (included) and
    `future` after it. A scene draws its layout, then, attempt after attempt, its road and traffic
    until the expert is valid over the whole future; the traffic of all scenes runs in one batch
    per attempt (the streams are the scenes' own, so batching changes nothing a scene draws)."""
    t_start = -(history - 1) * DT
    mix = np.asarray(cfg.layout_mix, float)
    layouts = [int(rng.choice(len(LAYOUTS), p=mix / mix.sum())) for rng in rngs]
    scenes: list = [None] * len(rngs)
    pending = list(range(len(rngs)))
    for attempt in range(1, MAX_ATTEMPTS + 1):
        drafts = [_draft(cfg, rngs[i], layouts[i], split == "stage2", t_start) for i in pending]
        records = simulate([d.traffic for d in drafts], n_records=history + future, t_start=t_start)
        failed = []
        for i, draft, rec in zip(pending, drafts, records):
            scenes[i] = _finish(draft, *rec, attempt, history - 1)
            if scenes[i] is None:
                failed.append(i)
        pending = failed
        if not pending:
            return scenes
    raise RuntimeError(f"no valid expert found for a {LAYOUTS[layouts[pending[0]]]} scene in {MAX_ATTEMPTS} attempts")


def _draft(cfg: WorldConfig, rng, layout: int, perturb_ego: bool, t_start: float) -> _Draft:
    road = BUILDERS[LAYOUTS[layout]](rng)
    built: dict[tuple, np.ndarray] = {}

    def route_path(route: list[int]) -> np.ndarray:
        """build_path of a route's lane centres, built once per route (vehicles of a lane share
        routes; no path array is ever changed in place)"""
        key = tuple(route)
        if key not in built:
            built[key] = build_path([road.lanes[k].centre for k in route])
        return built[key]

    lane, s_lo, s_hi = road.ego_starts[rng.integers(len(road.ego_starts))]
    route = _route(road, lane, rng)
    path = route_path(route)
    speed = road.speed_limit
    v0 = float(rng.uniform(0.6, 1.0)) * speed
    s_now = float(rng.uniform(s_lo, s_hi))
    s_start = max(2.0, s_now + t_start * v0)  # where the ego was at the first record
    left, right = road.lanes[lane].neighbours
    if LAYOUTS[layout] in ("straight", "curve") and rng.random() < 0.25 and max(left, right) >= 0:
        target = left if (left >= 0 and (right < 0 or rng.random() < 0.5)) else right
        path = lane_change_path(path, route_path([target]), s_now + rng.uniform(0, 10),
                                max(15.0, 3.0 * v0))
    ego = Vehicle(path=path, s=s_start, v=v0, v_des=v0 * float(rng.uniform(1.0, 1.1)), width=1.85,
                  length=4.084, cls="car")
    if perturb_ego:  # stage2: the ego starts off its lane centre, heading off, and the expert recovers
        ego.start_offset = float(np.clip(rng.normal(0, cfg.ego_perturbation), -0.8, 0.8))
        ego.start_yaw = -0.05 * ego.start_offset + float(rng.normal(0, 0.05 * cfg.ego_perturbation))
    _stop_on_path(road, route, ego)
    ego_now = path[int(s_now / PATH_STEP)]

    vehicles = [ego]
    walkers: list[Walker] = []
    n_groups = road.n_light_groups
    lights = np.zeros(n_groups, dtype=np.int8)
    light_change = np.inf
    if n_groups:
        lights[:] = (0, 2) if rng.random() < 0.65 else (2, 0)

    choices = ["brake", "pedestrian"]
    if max(left, right) >= 0 or LAYOUTS[layout] == "merge":
        choices.append("cut_in")
    if n_groups:
        choices.append("light")
    event = _pick(rng, choices) if rng.random() < cfg.event_rate else "none"
    t_event = float(rng.uniform(-1.0, 0.5))

    # background traffic along every lane near the ego, keeping the ego's own corridor clear
    for lane_id, ln in enumerate(road.lanes):
        if ln.turn:  # no spawning inside junctions
            continue
        dist = vector_lengths(ln.centre - ego_now)
        near = np.flatnonzero(dist < 60)
        if not len(near):
            continue
        s_pos = float(near[0]) + rng.exponential(100 / max(cfg.vehicle_density, 1e-3)) * 0.5
        while s_pos < near[-1]:
            point = ln.centre[min(int(s_pos), len(ln.centre) - 1)]
            own = lane_id in route
            rel = _point_s(path, point) - s_start if own else None
            clear = not own or rel < -14 or rel > 30 + 1.5 * v0
            if clear and (ln.stop_s is None or s_pos < ln.stop_s - 3):
                cls = _vehicle_class(rng)
                v_des = (5.0 if cls == "cyclist" else speed * (0.85 if cls == "truck" else 1.0)) * float(rng.uniform(0.8, 1.1))
                veh_route = _route(road, lane_id, rng)
                veh_path = route_path(veh_route)
                veh = _vehicle(veh_path, s_pos, cls, rng, v_des)
                ln_left, ln_right = ln.neighbours
                if rng.random() < cfg.lane_change_rate and max(ln_left, ln_right) >= 0 and not own:
                    tgt = ln_left if ln_left >= 0 else ln_right
                    if tgt not in route:
                        veh.path = lane_change_path(veh_path, route_path([tgt]),
                                                    s_pos + rng.uniform(5, 30), 3.0 * v_des)
                _stop_on_path(road, veh_route, veh)
                vehicles.append(veh)
            s_pos += 8.0 + v0 * 0.8 + rng.exponential(100 / max(cfg.vehicle_density, 1e-3))

    if event == "brake":  # a lead vehicle on the ego's path brakes hard
        cls = "car" if rng.random() < 0.8 else "truck"
        lead = _vehicle(path, s_start + ego.length / 2 + 8 + v0 * float(rng.uniform(1.0, 1.8)), cls, rng, v0)
        lead.v = v0
        lead.brake_at, lead.brake_decel = t_event, float(rng.uniform(3.0, 5.5))
        vehicles.append(lead)
    elif event == "cut_in":  # a vehicle from the neighbouring lane (or the ramp) moves in ahead of the ego
        src = left if left >= 0 else right
        if src < 0:  # merge layout, ego on the main road: the cut-in comes from the ramp
            src = len(road.lanes) - 1 if lane != len(road.lanes) - 1 else road.lanes[lane].neighbours[0]
        src_path = route_path(_route(road, src, rng))
        s_src = _point_s(src_path, path[int(s_start)]) + float(rng.uniform(4, 14))
        veh = _vehicle(src_path, s_src, "car", rng, v0 * float(rng.uniform(0.8, 1.0)))
        veh.v = veh.v_des
        s_change = s_src + veh.v * (t_event - t_start)
        veh.path = lane_change_path(src_path, path, s_change, max(12.0, veh.v * float(rng.uniform(2.0, 3.0))))
        vehicles.append(veh)
    elif event == "light":
        lights[:] = (0, 2)
        light_change = t_event - 1.0
    elif event == "pedestrian":  # someone steps onto the road ahead of the ego
        ahead = float(rng.uniform(10, 30))
        p = path[min(len(path) - 1, int(s_now + ahead))]
        tangent = path[min(len(path) - 1, int(s_now + ahead) + 1)] - p
        normal = np.array([-tangent[1], tangent[0]]) / max(np.linalg.norm(tangent), 1e-9)
        side = 1.0 if rng.random() < 0.5 else -1.0
        speed_w = float(rng.uniform(1.0, 1.8))
        w, l = _size("pedestrian", rng)
        walkers.append(Walker(start=p + side * normal * (LANE_WIDTH + 1.0), velocity=-side * normal * speed_w,
                              walk_from=t_event, width=w, length=l))

    for walk in road.sidewalks:  # pedestrians strolling along the sidewalks
        dist = vector_lengths(walk - ego_now)
        near = np.flatnonzero(dist[:-1] < 45)
        for _ in range(rng.poisson(cfg.pedestrian_rate) if len(near) else 0):
            i = int(_pick(rng, near))
            d = walk[i + 1] - walk[i]
            w, l = _size("pedestrian", rng)
            walkers.append(Walker(start=walk[i], velocity=d / np.linalg.norm(d) * rng.uniform(0.8, 1.6) * _pick(rng, (-1, 1)),
                                  walk_from=t_start, width=w, length=l))
    n_walk = len(walkers)
    for _ in range(int(rng.integers(0, cfg.max_static_obstacles + 1))):
        walk = road.sidewalks[rng.integers(len(road.sidewalks))]
        dist = vector_lengths(walk - ego_now)
        near = np.flatnonzero(dist < 40)
        if len(near):
            w, l = _size("obstacle", rng)
            walkers.append(Walker(start=walk[int(_pick(rng, near))], velocity=np.zeros(2), walk_from=np.inf, width=w, length=l))

    return _Draft(road, layout, event, Traffic(vehicles, walkers, lights, light_change), n_walk)


def _finish(draft: _Draft, rec_v, rec_w, rec_l, attempt: int, current: int) -> RawScene | None:
    """The scene from its draft and the records of its traffic; None when the expert is not valid."""
    vehicles, walkers = draft.traffic.vehicles, draft.traffic.walkers
    agents = agent_records(rec_v, rec_w)
    sizes = np.array([(v.width, v.length) for v in vehicles[1:]] + [(w.width, w.length) for w in walkers]).reshape(-1, 2)
    ego_rec = rec_v[:, 0]
    if not _expert_is_valid(draft.road, ego_rec, agents, sizes, current):
        return None
    classes = np.array([AGENT_CLASSES.index(v.cls) for v in vehicles[1:]] + [3] * draft.n_walkers
                       + [4] * (len(walkers) - draft.n_walkers), dtype=np.int8)
    return RawScene(road=draft.road, layout=draft.layout, event=EVENTS.index(draft.event), ego=ego_rec, agents=agents,
                    sizes=sizes, classes=classes, lights=rec_l, attempts=attempt, route=vehicles[0].path,
                    traffic=draft.traffic, current=current)


def agent_records(rec_v: np.ndarray, rec_w: np.ndarray) -> np.ndarray:
    """(A, records, 4) of a scene's agents (its vehicles but the ego, then its walkers) from the
    records of traffic.simulate."""
    return np.concatenate([rec_v[:, 1:], rec_w], axis=1).transpose(1, 0, 2)


def _expert_is_valid(road: RoadMap, ego: np.ndarray, agents: np.ndarray, sizes: np.ndarray, current: int) -> bool:
    """The expert's future, judged exactly as the open-loop metric judges a plan, plus the drivable area."""
    origin, yaw0 = ego[current, :2], ego[current, 2]
    future = to_frame(ego[current + 1:, :2], origin, yaw0)
    if len(agents):
        fut = agents[:, current + 1:]
        poses = np.concatenate([to_frame(fut[..., :2], origin, yaw0), (fut[..., 2:3] - yaw0)], axis=-1)
        if trajectory_collisions(future, poses, sizes, np.ones(poses.shape[:2], bool)).any():
            return False
    corners = ego_box_corners(future).reshape(-1, 2)
    c, s = np.cos(yaw0), np.sin(yaw0)
    world = origin + corners @ np.array([[c, s], [-s, c]])
    return bool(points_in_any_polygon(world, road.drivable).all())
