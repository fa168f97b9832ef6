"""Open-loop metrics and perception quality on hand-made trajectories and boxes."""
import numpy as np
import pytest

from uniuncer_mini.evaluation.metrics import detection_quality, per_scene_planning, planning_metrics


def _scene(n_agents=1):
    t = 0.5 * np.arange(1, 7)
    expert = np.stack([5.0 * t, np.zeros(6), np.zeros(6)], -1)[None]      # 5 m/s straight ahead
    return {"ego_future": expert, "agent_class": np.full((1, n_agents), -1, np.int8),
            "agent_future": np.zeros((1, n_agents, 6, 3)), "agent_size": np.ones((1, n_agents, 2))}


def test_l2_stp3_and_per_step_conventions():
    data = _scene()
    plan = data["ego_future"][..., :2].copy()
    plan[0, :, 1] = np.arange(1, 7)            # lateral error 1..6 m at steps 1..6
    m = planning_metrics(per_scene_planning(plan, data))
    assert m["l2_1s"] == pytest.approx(1.5)    # mean of steps 1-2
    assert m["l2_2s"] == pytest.approx(2.5)    # mean of steps 1-4
    assert m["l2_3s"] == pytest.approx(3.5)
    assert m["l2_avg"] == pytest.approx(2.5)
    assert (m["l2_1s_step"], m["l2_2s_step"], m["l2_3s_step"]) == pytest.approx((2, 4, 6))
    assert m["l2_avg_step"] == pytest.approx(4.0)


def test_collision_counted_only_where_the_expert_is_clear():
    data = _scene(n_agents=2)
    data["agent_class"][:] = 0
    data["agent_size"][:] = (2.0, 4.0)
    data["agent_future"][0, :, :, :2] = 100.0                 # far away ...
    data["agent_future"][0, 0, 3, :2] = (0.0, 0.0)            # ... except agent 0 sits at the origin at step 4
    data["agent_future"][0, 1, 5, :2] = (15.0, 0.0)           # agent 1 on the expert's last waypoint
    plan = np.zeros((1, 6, 2))                                # the plan stays at the origin
    per_scene = per_scene_planning(plan, data)
    assert per_scene["collision"][0].tolist() == [False, False, False, True, False, False]
    assert per_scene["expert_collision"][0].tolist() == [False] * 5 + [True]
    m = planning_metrics(per_scene)
    assert m["col_2s_step"] == pytest.approx(100.0)
    assert m["col_1s"] == 0.0 and m["col_2s"] == pytest.approx(25.0)   # 1 of 4 steps
    assert m["col_3s"] == pytest.approx(100 / 6)               # mean over 6 steps, step 6 not counted
    # the same plan along the expert's path: the expert's own collision at step 6 is not counted
    m = planning_metrics(per_scene_planning(data["ego_future"][..., :2], data))
    assert m["col_3s_step"] == 0.0 and m["col_avg"] == 0.0


def test_detection_quality_on_known_boxes():
    gt = [np.array([[[0, 0], [1, 0]], [[10, 0], [11, 0]]], float)]
    pred = [np.array([[[10.2, 0], [11.2, 0]], [[30, 0], [31, 0]], [[1, 0], [0, 0]]], float)]
    keep = [np.array([True, True, False])]
    q = detection_quality(pred, keep, gt, symmetric=False)
    assert q["precision"] == pytest.approx(0.5) and q["recall"] == pytest.approx(0.5)
    assert q["vertex_error"] == pytest.approx(0.2)
    keep = [np.array([True, True, True])]   # the reversed polyline [1,0]->[0,0] counts only when symmetric
    assert detection_quality(pred, keep, gt, symmetric=True)["recall"] == 1.0
    assert detection_quality(pred, keep, gt, symmetric=False)["recall"] == 0.5
