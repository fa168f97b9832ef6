"""The nine EPDMS sub-metrics on hand-built scenes: a straight two-lane road along x (the ego's lane
at y = -1.75 towards +x, the oncoming lane at y = +1.75), hand-written ego states, agents whose
boxes are given at every 0.1 s step."""
import numpy as np
import pytest

from uniuncer_mini.evaluation import scorer as S
from uniuncer_mini.evaluation import simulation as sim
from uniuncer_mini.evaluation.epdms import SUB_METRICS

T = 41  # 4 s at 0.1 s, the plan's start included
TIME = np.arange(T) * sim.DT


def road(**kw) -> S.ScoringScene:
    ego_lane = np.stack([np.linspace(-50, 150, 201), np.full(201, -1.75)], 1)
    defaults = dict(agent_boxes=np.zeros((0, T, 5)), agent_kind=np.zeros(0, int),
                    drivable=[np.array([[-50, -3.5], [150, -3.5], [150, 3.5], [-50, 3.5]], float)],
                    lanes=[ego_lane, (ego_lane * [1, -1])[::-1]], route=ego_lane)
    return S.ScoringScene(**(defaults | kw))


def drive(speed=10.0, y=-1.75, x0=0.0, accel=0.0, heading=0.0) -> np.ndarray:
    """States (T, 6) of the rear axle along heading from (x0, y): speed + accel t (never below 0)."""
    v = np.maximum(speed + accel * TIME, 0.0)
    s = np.concatenate([[0.0], np.cumsum(v[:-1] * sim.DT)])
    states = np.zeros((T, 6))
    states[:, sim.X], states[:, sim.Y] = x0 + s * np.cos(heading), y + s * np.sin(heading)
    states[:, sim.HEADING], states[:, sim.SPEED] = heading, v
    states[:, sim.ACCEL] = np.where(v > 0, accel, 0.0)
    return states


def agent(x0, y0, vx=0.0, vy=0.0, w=1.8, l=4.5) -> np.ndarray:
    """(1, T, 5) boxes of an agent moving at constant velocity, heading along +x."""
    return np.stack([x0 + vx * TIME, y0 + vy * TIME, np.full(T, w), np.full(T, l), np.zeros(T)], 1)[None]


def front_x(states, t=0):
    """x of the ego's front bumper at step t (heading +x)."""
    return states[t, sim.X] + S.REAR_AXLE_TO_CENTRE + S.EGO_LENGTH / 2


def scores(states, scene, **kw):
    out = S.sub_metrics(states, scene, **kw)
    assert set(out) == set(SUB_METRICS)
    return out


def test_a_clean_drive_scores_one_everywhere_also_when_tracked_by_the_simulator():
    assert scores(drive(), road()) == {m: 1.0 for m in SUB_METRICS}
    times = np.arange(9) * 0.5                                   # 8 poses at 2 Hz, 10 m/s along the lane
    plan = np.stack([10 * times, np.full(9, -1.75), np.zeros(9)], 1)
    tracked = sim.simulate(times, plan)
    assert scores(tracked, road()) == {m: 1.0 for m in SUB_METRICS}


def test_hitting_a_stopped_car_is_at_fault_and_a_static_object_costs_half():
    ego = drive()
    car = agent(front_x(ego) + 15, -1.75)                       # stopped in the lane, 15 m ahead
    out = scores(ego, road(agent_boxes=car, agent_kind=np.array([S.VEHICLE])))
    assert out["NC"] == 0.0 and out["TTC"] == 0.0
    cone = agent(front_x(ego) + 15, -1.75, w=0.5, l=0.5)
    assert scores(ego, road(agent_boxes=cone, agent_kind=np.array([S.STATIC])))["NC"] == S.STATIC_NC


def test_the_front_bumper_into_a_slower_car_is_at_fault():
    ego = drive(speed=10.0)
    car = agent(front_x(ego) + 2.25 + 5, -1.75, vx=5.0)          # 5 m gap, closing at 5 m/s
    assert scores(ego, road(agent_boxes=car, agent_kind=np.array([S.VEHICLE])))["NC"] == 0.0


def test_being_rear_ended_or_hit_while_stopped_is_not_at_fault():
    ego = drive(speed=10.0)
    rear_x = ego[0, sim.X] + S.REAR_AXLE_TO_CENTRE - S.EGO_LENGTH / 2
    chaser = agent(rear_x - 2.25 - 3, -1.75, vx=15.0)            # 3 m behind, 5 m/s faster
    out = scores(ego, road(agent_boxes=chaser, agent_kind=np.array([S.VEHICLE])))
    assert out["NC"] == 1.0 and out["TTC"] == 1.0                 # behind the ego: not counted by TTC either
    parked = drive(speed=0.0)
    chaser = agent(rear_x - 2.25 - 3, -1.75, vx=5.0)
    assert scores(parked, road(agent_boxes=chaser, agent_kind=np.array([S.VEHICLE])))["NC"] == 1.0


def test_a_lateral_hit_is_at_fault_only_while_straddling_lanes():
    ego = drive(speed=10.0)                                      # centred in its lane
    centre_x = ego[0, sim.X] + S.REAR_AXLE_TO_CENTRE
    side = agent(centre_x, 1.75, vx=10.0, vy=-1.0)               # drifts into the ego's side after 1.45 s
    kind = np.array([S.VEHICLE])
    assert scores(ego, road(agent_boxes=side, agent_kind=kind))["NC"] == 1.0
    straddling = drive(speed=10.0, y=-0.5)                       # corners in both lanes
    side = agent(centre_x, 2.5, vx=10.0, vy=-1.0)
    assert scores(straddling, road(agent_boxes=side, agent_kind=kind))["NC"] == 0.0


def test_leaving_the_drivable_area():
    assert scores(drive(heading=-0.2), road())["DAC"] == 0.0     # drifts over the right edge
    assert scores(drive(speed=3.0, heading=-0.02), road())["DAC"] == 1.0


def test_driving_against_the_traffic_over_one_second():
    oncoming = road(route=road().lanes[1][::-1])                 # keep LK out of it
    assert scores(drive(speed=10.0, y=1.75), oncoming)["DDC"] == 0.0   # 10 m per second
    assert scores(drive(speed=4.0, y=1.75), oncoming)["DDC"] == 0.5    # 4 m per second
    assert scores(drive(speed=1.5, y=1.75), oncoming)["DDC"] == 1.0


def test_entering_a_red_light_zone():
    zone = np.array([[[20, -3.5], [23, -3.5], [23, 0], [20, 0]]], float)
    red = np.ones((1, T), bool)
    assert scores(drive(), road(red_zones=zone, red=red))["TLC"] == 0.0
    assert scores(drive(), road(red_zones=zone, red=~red))["TLC"] == 1.0
    late = TIME[None] > 3.5                                      # red only once the ego is past it
    assert scores(drive(), road(red_zones=zone, red=late))["TLC"] == 1.0


def test_progress_and_its_ratio():
    assert S.ego_progress(drive(speed=10.0), road().route) == pytest.approx(40.0)
    assert S.ego_progress(drive(speed=10.0, heading=np.pi), road().route) == 0.0   # backwards: no progress
    assert scores(drive(speed=10.0), road(), best_progress=80.0)["EP"] == pytest.approx(0.5)
    assert S.ego_progress_ratio(2.0, 4.0) == 1.0                 # the best progress is under 5 m


def test_time_to_collision_without_a_collision():
    ego = drive(speed=10.0, accel=-5.0)                          # stops after 10 m
    car = agent(front_x(ego) + 11 + 2.25, -1.75)                 # its rear 11 m ahead of the front bumper
    out = scores(ego, road(agent_boxes=car, agent_kind=np.array([S.VEHICLE])))
    assert out["NC"] == 1.0 and out["TTC"] == 0.0                # projected 0.9 s ahead, it would have hit
    follow = agent(front_x(ego) + 2.25 + 5, -1.75, vx=10.0)      # 5 m ahead at the same speed: never close
    assert scores(drive(speed=10.0), road(agent_boxes=follow, agent_kind=np.array([S.VEHICLE])))["TTC"] == 1.0


def test_lane_keeping_counts_consecutive_steps_outside_intersections():
    assert scores(drive(y=-0.75), road())["LK"] == 0.0           # 1 m off the route for 4 s
    assert scores(drive(y=-1.45), road())["LK"] == 1.0           # 0.3 m off
    junction = [np.array([[5, -4], [35, -4], [35, 4], [5, 4]], float)]
    assert scores(drive(y=-0.75), road(intersections=junction))["LK"] == 1.0   # 4 steps before it, 7 after
    junction = [np.array([[10, -4], [30, -4], [30, 4], [10, 4]], float)]
    assert scores(drive(y=-0.75), road(intersections=junction))["LK"] == 0.0   # 9 before, 12 after: the count goes on


def test_comfort_of_the_trajectory_and_of_consecutive_plans():
    assert scores(drive(accel=-2.0), road())["HC"] == 1.0
    assert scores(drive(speed=20.0, accel=-4.5), road())["HC"] == 0.0   # beyond -4.05 m/s^2
    assert scores(drive(accel=-3.0), road())["HC"] == 0.0        # stops at 3.3 s: a jerk of 30 m/s^3
    steady = drive(speed=10.0)
    assert scores(steady, road(), previous=drive(speed=10.0, x0=-5.0))["EC"] == 1.0
    assert scores(steady, road(), previous=drive(speed=12.0, x0=-6.0, accel=-2.0))["EC"] == 0.0  # 2 m/s^2 apart


def test_lane_distances_skip_only_lanes_out_of_reach():
    """Against brute force (every point to every vertex of densely resampled lines): the
    distances up to `reach` are exact; lanes out of reach are inf."""
    rng = np.random.default_rng(0)
    lines = [np.cumsum(rng.normal(0, 1, (30, 2)), 0) + rng.uniform(-40, 40, 2) for _ in range(12)]
    points = rng.uniform(-20, 20, (60, 2))
    dense = [np.concatenate([np.linspace(a, b, 200) for a, b in zip(line[:-1], line[1:])]) for line in lines]
    brute = np.stack([np.linalg.norm(points[:, None] - d[None], axis=-1).min(1) for d in dense], 1)
    reach = 3.0
    dist, _ = S.lane_distances(points, lines, reach)
    near = brute <= reach
    assert near.any() and (~near).any()
    np.testing.assert_allclose(dist[near], brute[near], atol=1e-3)
    assert (dist[~near] > reach - 1e-3).all()
    np.testing.assert_allclose(S.lane_distances(points, lines)[0], brute, atol=1e-3)
