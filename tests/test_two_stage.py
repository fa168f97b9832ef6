"""The two-stage evaluation: stage-2 candidates from varied expert plans, the per-scene contract
of issue 10, the human filter on stage 1, against hand-made plans and the expert itself."""
import numpy as np
import pytest

from uniuncer_mini.evaluation import navhard, two_stage
from uniuncer_mini.evaluation.epdms import SUB_METRICS
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.scenario import CURRENT


@pytest.fixture(scope="module")
def group():
    return navhard.build_groups(WorldConfig(), 0, [3])[0]


def test_varied_plans_scale_the_pace_and_shift_sideways():
    v = 6.0
    straight = np.stack([v * navhard.PLAN_TIMES[1:], np.zeros(8)], 1)
    plans = two_stage.varied_plans(straight)
    assert len(plans) == len(two_stage.CANDIDATE_SPEEDS) * len(two_stage.CANDIDATE_OFFSETS)
    variations = [(s, o) for s in two_stage.CANDIDATE_SPEEDS for o in two_stage.CANDIDATE_OFFSETS]
    for k, (speed, offset) in enumerate(variations):
        np.testing.assert_allclose(plans[k][:, 0], speed * v * navhard.PLAN_TIMES[1:], atol=1e-9)   # past the end too
        np.testing.assert_allclose(plans[k][:, 1], offset * navhard.PLAN_TIMES[1:] / 4.0, atol=1e-9)
    np.testing.assert_allclose(plans[4], straight, atol=1e-12)  # pace 1, no offset: the expert's plan


def test_a_candidate_starts_where_its_plan_took_the_ego_4_s_on(group):
    cands = two_stage.candidates(group, 0)
    assert len(cands) == 9
    unchanged = cands[4]                                      # the expert's own plan, tracked
    assert unchanged.now == group.current + navhard.FUTURE
    expert_end = two_stage.expert_plan(group, group.current)[-1]
    assert np.linalg.norm(unchanged.start - expert_end) < 1.0
    scene = navhard.frame_at(unchanged.run, unchanged.now)
    np.testing.assert_array_equal(scene.ego[CURRENT], unchanged.run.ego[unchanged.now])
    assert scene.ego.shape[0] == CURRENT + 1 + navhard.FUTURE   # its own 4 s future


def test_evaluation_follows_the_per_scene_contract_and_filters_stage_1_by_the_expert(group):
    metrics, per_scene = two_stage.evaluate(two_stage.reference_planners()["expert"], [group], WorldConfig(),
                                            progress=False)
    stage, half, distance = per_scene["stage"], per_scene["half"], per_scene["distance"]
    assert (stage == 1).sum() == 2 and (stage == 2).sum() == 18 and set(half) == {0, 1}
    assert np.isnan(distance[stage == 1]).all() and np.isfinite(distance[stage == 2]).all()
    for m in SUB_METRICS:
        assert ((per_scene[f"sub_{m}"] >= 0) & (per_scene[f"sub_{m}"] <= 1)).all()
        if m != "EC":  # the expert's own plan passes or is filtered (EP: its plan stored in float32); EC
            np.testing.assert_allclose(per_scene[f"sub_{m}"][stage == 1], 1, atol=1e-6)  # compares it with the companion's
    assert {"epdms", "epdms_stage1", "epdms_stage2", "stage1_NC", "stage2_EC"} <= set(metrics)
    assert 0 <= metrics["epdms"] <= 100
    assert "| expert | 1 |" in two_stage.table({"expert": metrics})
    # the columns variant: the same filtered columns, the stage-1 score of the unfiltered sub-metrics
    columns, per_scene_c = two_stage.evaluate(two_stage.reference_planners()["expert"], [group], WorldConfig(),
                                              progress=False, filter_variant="columns")
    for m in SUB_METRICS:
        np.testing.assert_array_equal(per_scene_c[f"sub_{m}"], per_scene[f"sub_{m}"])
    assert columns["epdms_stage1"] <= metrics["epdms_stage1"]
    np.testing.assert_array_equal(per_scene_c["score"][stage == 2], per_scene["score"][stage == 2])


def test_training_frames_have_4_s_futures_and_the_first_k_are_those_of_a_smaller_set(tmp_path, monkeypatch):
    monkeypatch.setenv("UNIUNCER_CACHE", str(tmp_path))
    small, large = navhard.training_frames(WorldConfig(), 3, 5, False), navhard.training_frames(WorldConfig(), 60, 5, False)
    assert small["ego_future"].shape == (3, 8, 3) and small["agent_future"].shape[2] == 8
    for k in small:
        np.testing.assert_array_equal(small[k], large[k][:3])
    np.testing.assert_array_equal(navhard.training_frames(WorldConfig(), 3, 5, False)["raster"], small["raster"])  # cached


def test_the_stage_1_frames_are_observed_as_the_benchmark_frames_are():
    """evaluate's stage-1 observations of group 0 are navhard.samples' (what notebook 03 draws)."""
    seen = []
    groups = navhard.build_groups(WorldConfig(), 0, range(1))
    prepared = [{half: two_stage.PreparedHalf(two_stage.reference(groups[0], groups[0].current - half), [])
                 for half in (0, 1)}]   # no candidates: only stage 1 is observed
    with pytest.raises(ValueError, match="stage-2 candidate"):   # aggregate needs candidates
        two_stage.evaluate(lambda data: seen.append(data) or np.zeros((len(data["raster"]), 8, 2)), groups,
                           WorldConfig(), seed=0, progress=False, prepared=prepared)
    np.testing.assert_array_equal(seen[0]["raster"], navhard.samples(WorldConfig(), 0, [0], (1, 0))["raster"])


def test_the_constant_velocity_plan_extrapolates_the_ego_velocity():
    frames = {"ego_status": np.zeros((2, 4, 8))}
    frames["ego_status"][:, -1, 4:6] = (8.0, 1.0)
    plans = two_stage.reference_planners()["constant velocity"](frames)
    np.testing.assert_allclose(plans, np.broadcast_to(np.outer(navhard.PLAN_TIMES[1:], [8.0, 1.0]), (2, 8, 2)))


@pytest.mark.parametrize("args, flag", [(["--groups", "0"], "--groups"), (["--planners", "oracle"], "--planners")])
def test_cli_refuses_bad_arguments(args, flag, capsys):
    with pytest.raises(SystemExit) as exit_info:
        two_stage.main(args)
    assert exit_info.value.code == 2 and flag in capsys.readouterr().err
