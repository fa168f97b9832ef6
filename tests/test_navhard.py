"""Scenes of the two-stage benchmark and the score of a plan in them, against the world's own
records and hand-made plans."""
import numpy as np
import pytest

from uniuncer_mini.evaluation import navhard
from uniuncer_mini.evaluation.epdms import epdms
from uniuncer_mini.evaluation.scorer import ego_corners, ego_progress
from uniuncer_mini.geometry import to_frame
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.observe import observe
from uniuncer_mini.world.scenario import CURRENT, agent_records
from uniuncer_mini.world.traffic import simulate as run_traffic


@pytest.fixture(scope="module")
def groups():
    return navhard.build_groups(WorldConfig(), 0, range(24))


def test_a_group_is_two_frames_with_their_own_history_and_a_4_s_expert_future(groups):
    raw = groups[0]
    assert raw.ego.shape[0] == navhard.HISTORY + navhard.FUTURE and raw.current == navhard.HISTORY - 1
    now, before = navhard.frame(raw, 0), navhard.frame(raw, 1)
    np.testing.assert_array_equal(now.ego[CURRENT], raw.ego[raw.current])
    np.testing.assert_array_equal(before.ego[CURRENT], raw.ego[raw.current - 1])
    for f in (now, before):
        sample = observe(f, WorldConfig(), np.random.default_rng(0), False)
        assert sample["ego_future"].shape == (8, 3) and sample["agent_future"].shape[1:] == (8, 3)
        assert sample["ego_past"].shape == (4, 3)
    # the companion's expert drives through where the ego is at t = 0
    companion = observe(before, WorldConfig(), np.random.default_rng(0), False)
    at_zero = to_frame(raw.ego[raw.current, :2], before.ego[CURRENT, :2], before.ego[CURRENT, 2])
    np.testing.assert_allclose(companion["ego_future"][0, :2], at_zero, atol=1e-5)


def test_the_scoring_scene_replays_the_world_records_on_the_scorer_grid(groups):
    f = navhard.frame(groups[1], 0)
    scene = navhard.scoring_scene(f)
    origin, yaw0 = f.ego[CURRENT, :2], f.ego[CURRENT, 2]
    records = f.agents[:, CURRENT:]
    assert scene.agent_boxes.shape == (len(f.agents), navhard.STEPS, 5)
    for k in range(navhard.FUTURE + 1):   # every 5th step is a record
        expected = to_frame(records[:, k, :2], origin, yaw0)
        np.testing.assert_allclose(scene.agent_boxes[:, 5 * k, :2], expected, atol=1e-9)
    between = 0.6 * records[:, 0, :2] + 0.4 * records[:, 1, :2]      # 0.2 s: two fifths of the way
    np.testing.assert_allclose(scene.agent_boxes[:, 2, :2], to_frame(between, origin, yaw0), atol=1e-9)
    np.testing.assert_allclose(scene.agent_boxes[:, 0, 2:4], f.sizes)
    assert set(scene.agent_kind) <= {navhard.VEHICLE, navhard.CYCLIST, navhard.PEDESTRIAN, navhard.STATIC}
    assert scene.red.shape == (len(scene.red_zones), navhard.STEPS)


def test_plan_headings_follow_the_direction_of_travel_and_hold_when_standing():
    straight = np.stack([np.arange(1, 9) * 2.0, np.zeros(8)], 1)
    np.testing.assert_allclose(navhard.plan_poses(straight)[:, 2], 0.0)
    left = np.stack([np.zeros(8), np.arange(1, 9) * 1.0], 1)         # sideways to the left
    np.testing.assert_allclose(navhard.plan_poses(left)[1:, 2], np.pi / 2)
    np.testing.assert_allclose(navhard.plan_poses(np.zeros((8, 2)))[:, 2], 0.0)


def test_a_constant_speed_straight_plan_is_tracked_on_it():
    v = 8.0
    plan = np.stack([v * navhard.PLAN_TIMES[1:], np.zeros(8)], 1)
    states = navhard.track_plan(plan, v)
    centre = ego_corners(states).mean(1)
    assert states.shape == (navhard.STEPS, 6)
    np.testing.assert_allclose(centre[::5, 0], v * navhard.PLAN_TIMES, atol=0.3)
    np.testing.assert_allclose(centre[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(states[:, 3], v, atol=0.2)


def test_an_ego_scripted_where_it_was_changes_nothing_and_traffic_reacts_to_an_ego_that_stops(groups):
    changed = 0
    for raw in groups[:12]:
        again = run_traffic([raw.traffic], n_records=len(raw.ego), t_start=-raw.current * navhard.RECORD_DT,
                            ego_scripts=[np.where(np.arange(len(raw.ego))[:, None] > raw.current, raw.ego, np.nan)])[0]
        np.testing.assert_array_equal(again[0][:, 0], raw.ego)
        np.testing.assert_array_equal(agent_records(again[0], again[1]), raw.agents)
        stop = navhard.track_plan(np.zeros((8, 2)), float(raw.ego[raw.current, 3]))
        reacted = navhard.react(raw, raw.current, stop)
        original = navhard.frame(raw, 0)
        np.testing.assert_array_equal(reacted.agents[:, :CURRENT + 1], original.agents[:, :CURRENT + 1])  # the past
        walkers = raw.classes >= 3
        np.testing.assert_array_equal(reacted.agents[walkers], original.agents[walkers])               # replayed
        changed += not np.array_equal(reacted.agents, original.agents)
        np.testing.assert_allclose(reacted.ego[CURRENT + 1:, 3], stop[5::5, 3], atol=1e-9)          # put there
    assert changed > 0


def test_the_expert_scores_above_standing_still_and_rarely_fails_a_multiplier(groups):
    expert, still = [], []
    for raw in groups:
        f = navhard.frame(raw, 0)
        sample = observe(f, WorldConfig(), np.random.default_rng(0), False)
        sub, states = navhard.score_plan(sample["ego_future"][:, :2], raw, raw.current)
        expert.append(sub)
        route = navhard.scoring_scene(f).route
        still.append(navhard.score_plan(np.zeros((8, 2)), raw, raw.current, ego_progress(states, route))[0])
    expert, still = ({m: np.array([s[m] for s in rows]) for m in rows[0]} for rows in (expert, still))
    assert np.all(expert["EP"] == 1)           # its own progress is the best
    assert expert["NC"].mean() >= 0.9 and expert["DAC"].mean() >= 0.9
    assert epdms(expert).mean() > epdms(still).mean() and still["EP"].mean() < 0.8

