"""Scenes of the two-stage benchmark (a Navhard analogue, REFERENCE.md section 5), and the nine
EPDMS sub-metrics of a 4 s plan in them.

A group is one run of the world with 5 history records (t = -2 .. 0 s) and 8 future ones (4 s at
2 Hz): its stage-1 frame at t = 0 (half 0) and the companion frame 0.5 s earlier (half 1), each
with its own 4-frame history and 8-pose expert future (`frame`, then `observe.observe` as for any
scene). `scoring_scene` turns a frame into what the scorer reads, in that frame's ego frame on the
scorer's 0.1 s grid: agent boxes (interpolated between the 2 Hz records), their kinds, the drivable
area, lane centre lines, the expert's route, junction areas and red-light zones. `score_plan`
tracks an 8-pose plan (simulation.simulate: LQR on a kinematic bicycle) and scores the tracked
states (scorer.sub_metrics).

Agents react to the plan (`react`): the group's world run again, the ego put where the tracked
plan has it at every record, the other vehicles' IDM seeing it as any vehicle (pedestrians walk on
as recorded). The stage-2 candidates and the evaluation of a planner are in `two_stage`.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from tqdm import tqdm

from ..geometry import from_frame, to_frame, wrap_angle
from ..world.config import WorldConfig
from ..world.dataset import cached, stack
from ..world.observe import observe
from ..world.roads import LANE_WIDTH, left_normals
from ..world.scenario import AGENT_CLASSES, CURRENT, RawScene, agent_records, build_scenes
from ..world.traffic import simulate as run_traffic
from .scorer import CYCLIST, PEDESTRIAN, REAR_AXLE_TO_CENTRE, STATIC, VEHICLE, ScoringScene, sub_metrics
from .simulation import DT, HEADING, SPEED, X, Y, simulate

HISTORY, FUTURE = CURRENT + 2, 8    # records up to t = 0 (one more than a scene: the companion's history)
RECORD_DT = 0.5                     # s between records
PLAN_TIMES = RECORD_DT * np.arange(FUTURE + 1)   # s: the ego now, then the plan's 8 poses
STEPS = round(PLAN_TIMES[-1] / DT) + 1           # scorer steps over the plan (0.1 s)
KIND = {"car": VEHICLE, "truck": VEHICLE, "cyclist": CYCLIST, "pedestrian": PEDESTRIAN, "obstacle": STATIC}
RED_ZONE_LENGTH = 3.0               # m past a stop line that a red light closes
NAVHARD_STREAM = 2                  # random streams (seed, NAVHARD_STREAM, group): apart from stage1 / stage2


def build_groups(cfg: WorldConfig, seed: int, groups) -> list[RawScene]:
    """The world runs of groups `groups` (indices), each from its own random stream."""
    rngs = [np.random.default_rng([seed, NAVHARD_STREAM, i]) for i in groups]
    return build_scenes(cfg, rngs, "stage1", history=HISTORY, future=FUTURE)


def frame_at(run: RawScene, now: int) -> RawScene:
    """Record `now` of a world run as a scene of its own: CURRENT + 1 records of history up to it,
    FUTURE after it."""
    part = slice(now - CURRENT, now + 1 + FUTURE)
    return dataclasses.replace(run, ego=run.ego[part], agents=run.agents[:, part], lights=run.lights[part],
                               current=CURRENT)


def frame(group: RawScene, half: int) -> RawScene:
    """A group's frame at t = 0 (half 0) or 0.5 s earlier (half 1)."""
    return frame_at(group, group.current - half)


def samples(cfg: WorldConfig, seed: int, groups, halves=(0, 1), progress: bool = False) -> dict:
    """The observed frames of groups `groups`, the given halves of each (in that order), stacked
    like a world dataset: 8-pose ego and agent futures, the stage-1 sensor."""
    out, groups = [], list(groups)
    chunk = 50   # groups built at once
    for start in tqdm(range(0, len(groups), chunk), desc="navhard frames", unit=f"{chunk} groups",
                      disable=not progress):
        part = groups[start:start + chunk]
        for g, group in zip(part, build_groups(cfg, seed, part)):
            out += [observe(frame(group, half), cfg, np.random.default_rng([seed, NAVHARD_STREAM, g, half]), False)
                    for half in halves]
    return stack(out)


def training_frames(cfg: WorldConfig, n: int, seed: int, progress: bool = True) -> dict:
    """n frames to learn 4 s plans from, the stage-1 frames (half 0) of groups 0..n-1 of world
    seed `seed` (distinct scenes: a companion frame is nearly its group's other one), cached
    like a world dataset; the first k of them are those of a smaller n."""
    return cached(cfg, n, seed, "navhard", lambda: samples(cfg, seed, range(n), (0,), progress))


def _replay(records: np.ndarray) -> np.ndarray:
    """(A, 9, 4) records at PLAN_TIMES -> (A, STEPS, 3) x, y, yaw on the scorer's grid (the yaw
    interpolated along its unwrapped path)."""
    t = DT * np.arange(STEPS)
    yaw = np.unwrap(records[..., 2], axis=1)
    out = np.empty(records.shape[:1] + (STEPS, 3))
    for a in range(len(records)):
        out[a, :, 0] = np.interp(t, PLAN_TIMES, records[a, :, 0])
        out[a, :, 1] = np.interp(t, PLAN_TIMES, records[a, :, 1])
        out[a, :, 2] = np.interp(t, PLAN_TIMES, yaw[a])
    return out


def _strip(centre: np.ndarray, width: float) -> np.ndarray:
    """The polygon (2P, 2) a band of `width` along a centre line (P, 2) covers."""
    side = left_normals(centre) * width / 2
    return np.concatenate([centre + side, (centre - side)[::-1]])


def route(scene: RawScene) -> np.ndarray:
    """(P, 2) the expert's path in a scene's (a frame's) ego frame at t = 0."""
    return to_frame(scene.route, scene.ego[scene.current, :2], scene.ego[scene.current, 2])


def scoring_scene(scene: RawScene) -> ScoringScene:
    """What the scorer reads of a scene (a frame), in its ego frame at t = 0, for the next 4 s."""
    now = scene.current
    origin, yaw0 = scene.ego[now, :2], scene.ego[now, 2]
    road = scene.road
    future = scene.agents[:, now:now + FUTURE + 1]
    local = np.concatenate([to_frame(future[..., :2], origin, yaw0), future[..., 2:3] - yaw0], -1)
    poses = _replay(local)
    sizes = np.broadcast_to(scene.sizes[:, None], poses.shape[:2] + (2,))
    boxes = np.concatenate([poses[..., :2], sizes, wrap_angle(poses[..., 2:3])], -1)   # x, y, w, l, yaw
    zones, red = [], []
    records_at = np.minimum(np.floor(DT * np.arange(STEPS) / RECORD_DT + 1e-9).astype(int), FUTURE) + now
    for lane in road.lanes:
        if lane.stop_s is None or lane.light_group < 0:
            continue
        i = int(np.searchsorted(lane.arc_length, lane.stop_s))
        ahead = lane.centre[i:i + int(RED_ZONE_LENGTH) + 1]      # the centre line is 1 m dense
        if len(ahead) < 2:
            continue
        band = _strip(np.stack([ahead[0], ahead[-1]]), LANE_WIDTH)
        zones.append(to_frame(band, origin, yaw0))
        red.append(scene.lights[records_at, lane.light_group] == 2)
    return ScoringScene(
        agent_boxes=boxes, agent_kind=np.array([KIND[AGENT_CLASSES[c]] for c in scene.classes], int),
        drivable=[to_frame(p, origin, yaw0) for p in road.drivable],
        lanes=[to_frame(lane.centre, origin, yaw0) for lane in road.lanes],
        route=route(scene), lane_width=LANE_WIDTH,
        intersections=[to_frame(_strip(lane.centre, LANE_WIDTH), origin, yaw0) for lane in road.lanes if lane.turn],
        red_zones=np.array(zones).reshape(-1, 4, 2), red=np.array(red, bool).reshape(-1, STEPS))


def plan_poses(plan: np.ndarray) -> np.ndarray:
    """(9, 3) poses of the ego's centre now and along an 8-pose plan (8, 2) in its ego frame, each
    heading the direction of travel through it (held where the plan stands still)."""
    xy = np.concatenate([np.zeros((1, 2)), np.asarray(plan, float)])
    step = np.diff(xy, axis=0)
    through = np.concatenate([step[:1], step[:-1] + step[1:], step[-1:]])    # around each pose
    heading = np.zeros(len(xy))
    for k in range(1, len(xy)):
        moving = np.hypot(*through[k]) > 1e-3
        heading[k] = np.arctan2(through[k, 1], through[k, 0]) if moving else heading[k - 1]
    return np.concatenate([xy, heading[:, None]], 1)


def track_plan(plan: np.ndarray, speed: float) -> np.ndarray:
    """Tracked rear-axle states (STEPS, 6) of an 8-pose plan of the ego's centre, from the ego at
    rest in its frame with this speed."""
    poses = plan_poses(plan)
    rear = poses.copy()
    rear[:, :2] -= REAR_AXLE_TO_CENTRE * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], 1)
    rear[0, :2] = (-REAR_AXLE_TO_CENTRE, 0.0)
    return simulate(PLAN_TIMES, rear, np.array([-REAR_AXLE_TO_CENTRE, 0.0, 0.0, speed, 0.0, 0.0]))


def centre_poses(states: np.ndarray) -> np.ndarray:
    """(T, 3) x, y, heading of the ego's centre from rear-axle states (T, 6)."""
    heading = states[:, HEADING]
    return np.stack([states[:, X] + REAR_AXLE_TO_CENTRE * np.cos(heading),
                     states[:, Y] + REAR_AXLE_TO_CENTRE * np.sin(heading), heading], 1)


def drive(run: RawScene, now: int, states: np.ndarray, records: int | None = None) -> RawScene:
    """The world run again, the ego put at the tracked states (STEPS, 6) (rear axle, in the ego frame
    of record `now`) in the FUTURE records after `now`, where the run put it before as before, and
    driving itself elsewhere; `records` (default the run's) long. The other vehicles react to it."""
    records = len(run.ego) if records is None else records
    origin, yaw0 = run.ego[now, :2], run.ego[now, 2]
    at_records = states[::round(RECORD_DT / DT)][1:]                           # the FUTURE records
    at = centre_poses(at_records)
    script = np.full((records, 4), np.nan)
    if run.ego_script is not None:
        script[:len(run.ego_script)] = run.ego_script[:records]
    rows = now + 1 + np.arange(FUTURE)
    script[rows, :2] = from_frame(at[:, :2], origin, yaw0)
    script[rows, 2], script[rows, 3] = at[:, 2] + yaw0, at_records[:, SPEED]
    rec_v, rec_w, rec_l = run_traffic([run.traffic], n_records=records, t_start=-run.current * RECORD_DT,
                                      ego_scripts=[script])[0]
    return dataclasses.replace(run, ego=rec_v[:, 0], agents=agent_records(rec_v, rec_w), lights=rec_l,
                               ego_script=script)


def react(run: RawScene, now: int, states: np.ndarray) -> RawScene:
    """Record `now` of a run as a scene (`frame_at`), its agents reacting to the tracked plan."""
    return frame_at(drive(run, now, states), now)


def score_plan(plan: np.ndarray, run: RawScene, now: int, best_progress: float | None = None,
               previous: np.ndarray | None = None, reactive: bool = True) -> tuple[dict, np.ndarray]:
    """(the nine sub-metrics, the tracked states) of an 8-pose plan (8, 2) in the ego frame of
    record `now` of a world run (a group's half h: now = group.current - h), its agents reacting
    to the tracked plan (or, reactive=False, replaying the run); best_progress and previous (the
    tracked states of the plan 0.5 s earlier) as scorer.sub_metrics."""
    scene = frame_at(run, now)
    states = track_plan(plan, float(scene.ego[CURRENT, 3]))
    scoring = scoring_scene(react(run, now, states) if reactive else scene)
    return sub_metrics(states, scoring, best_progress, previous=previous), states

