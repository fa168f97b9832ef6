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
as recorded). Not yet here: the stage-2 candidates, the planners of the benchmark.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .config import WorldConfig
from .geometry import from_frame, to_frame, wrap_angle
from .roads import LANE_WIDTH, left_normals
from .scenario import AGENT_CLASSES, CURRENT, RawScene, agent_records, build_scenes
from .scorer import CYCLIST, PEDESTRIAN, REAR_AXLE_TO_CENTRE, STATIC, VEHICLE, ScoringScene, sub_metrics
from .simulation import DT, HEADING, SPEED, X, Y, simulate
from .traffic import simulate as run_traffic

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


def frame(raw: RawScene, half: int) -> RawScene:
    """The frame at t = 0 (half 0) or 0.5 s earlier (half 1) as a scene of its own: CURRENT + 1
    records of history up to it, FUTURE after it."""
    start = raw.current - half - CURRENT
    part = slice(start, start + CURRENT + 1 + FUTURE)
    return dataclasses.replace(raw, ego=raw.ego[part], agents=raw.agents[:, part], lights=raw.lights[part],
                               current=CURRENT)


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
        route=to_frame(scene.route, origin, yaw0), lane_width=LANE_WIDTH,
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


def react(group: RawScene, half: int, states: np.ndarray) -> RawScene:
    """The frame `half` of a group (`frame`) with its world run again, the ego at the tracked states
    (STEPS, 6) (rear axle, in that frame's ego frame) at every record after the frame's t = 0."""
    now = group.current - half
    origin, yaw0 = group.ego[now, :2], group.ego[now, 2]
    at = states[::round(RECORD_DT / DT)][1:]                                    # the FUTURE records
    centre = at[:, [X, Y]] + REAR_AXLE_TO_CENTRE * np.stack([np.cos(at[:, HEADING]), np.sin(at[:, HEADING])], 1)
    script = np.full((len(group.ego), 4), np.nan)
    rows = now + 1 + np.arange(FUTURE)   # within the run for both halves: it records FUTURE after t = 0
    script[rows, :2] = from_frame(centre, origin, yaw0)
    script[rows, 2], script[rows, 3] = at[:, HEADING] + yaw0, at[:, SPEED]
    rec_v, rec_w, rec_l = run_traffic([group.traffic], n_records=len(group.ego), t_start=-group.current * RECORD_DT,
                                      ego_scripts=[script])[0]
    return frame(dataclasses.replace(group, ego=rec_v[:, 0], agents=agent_records(rec_v, rec_w), lights=rec_l), half)


def score_plan(plan: np.ndarray, group: RawScene, half: int, best_progress: float | None = None,
               previous: np.ndarray | None = None, reactive: bool = True) -> tuple[dict, np.ndarray]:
    """(the nine sub-metrics, the tracked states) of an 8-pose plan (8, 2) in the ego frame of a
    group's frame `half`, its agents reacting to the tracked plan (or, reactive=False, replaying
    the world's run); best_progress and previous (the tracked states of the plan 0.5 s earlier)
    as scorer.sub_metrics."""
    scene = frame(group, half)
    states = track_plan(plan, float(scene.ego[CURRENT, 3]))
    scoring = scoring_scene(react(group, half, states) if reactive else scene)
    return sub_metrics(states, scoring, best_progress, previous=previous), states


def reference_plans(scene: RawScene, sample: dict) -> dict:
    """Plans that need no training, (8, 2) in the frame's ego frame: the expert's own future,
    standing still, and constant velocity straight ahead at the ego's speed."""
    speed = float(scene.ego[CURRENT, 3])
    return {"expert": sample["ego_future"][:, :2], "standing still": np.zeros((FUTURE, 2)),
            "constant velocity": np.stack([speed * PLAN_TIMES[1:], np.zeros(FUTURE)], 1)}


def main(argv=None) -> int:
    """python -m uniuncer_mini.navhard --groups 60: the stage-1 sub-metrics and EPDMS (%) of the
    reference plans over both halves of the groups, agents reacting; EP against the expert's progress."""
    import argparse
    from tqdm import tqdm
    from .epdms import SUB_METRICS, epdms
    from .observe import observe
    from .scorer import ego_progress
    parser = argparse.ArgumentParser(prog="python -m uniuncer_mini.navhard", description=main.__doc__)
    parser.add_argument("--groups", type=int, default=60, help="groups (two frames each), default 60")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.groups < 1:
        parser.error(f"--groups must be >= 1, got {args.groups}")
    cfg = WorldConfig()
    rows: dict = {}
    for g, group in enumerate(tqdm(build_groups(cfg, args.seed, range(args.groups)), desc="groups", unit="group")):
        for half in (0, 1):
            scene = frame(group, half)
            plans = reference_plans(scene, observe(scene, cfg, np.random.default_rng([args.seed, g, half]), False))
            sub, states = score_plan(plans.pop("expert"), group, half)
            best = ego_progress(states, scoring_scene(scene).route)
            rows.setdefault("expert", []).append(sub)
            for name, plan in plans.items():
                rows.setdefault(name, []).append(score_plan(plan, group, half, best)[0])
    print("| plan | " + " | ".join(SUB_METRICS) + " | EPDMS |\n|:--|" + "--|" * (len(SUB_METRICS) + 1))
    for name, subs in rows.items():
        table = {m: np.array([s[m] for s in subs]) for m in SUB_METRICS}
        print(f"| {name} | " + " | ".join(f"{100 * table[m].mean():.1f}" for m in SUB_METRICS)
              + f" | {100 * epdms(table).mean():.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
