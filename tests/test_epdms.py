"""EPDMS, the human filter and the two-stage aggregation against hand-computed scores."""
import numpy as np
import pytest

from uniuncer_mini.evaluation import epdms as E


def _sub(n, **values):
    return {m: np.asarray(values.get(m, np.ones(n)), float) for m in E.SUB_METRICS}


def test_epdms_by_hand():
    sub = _sub(4, NC=[1, 0.5, 1, 1], DAC=[1, 1, 0, 1], EP=[1, 1, 1, 0.8], TTC=[1, 1, 1, 0])
    np.testing.assert_allclose(E.epdms(sub), [1.0, 0.5, 0.0, (5 * 0.8 + 5 * 0 + 2 + 2 + 2) / 16])


def test_the_human_filter_in_both_devkit_variants():
    agent = _sub(2, DAC=[0, 0], EP=[0.5, 0.5])
    expert = _sub(2, DAC=[0, 1])                            # the expert leaves the drivable area in scene 0
    filtered, score = E.human_filter(agent, expert)
    np.testing.assert_array_equal(filtered["DAC"], [1, 0])
    np.testing.assert_allclose(score, [(5 * 0.5 + 11) / 16, 0.0])
    columns, unfiltered = E.human_filter(agent, expert, "columns")
    np.testing.assert_array_equal(columns["DAC"], [1, 0])
    np.testing.assert_allclose(unfiltered, [0.0, 0.0])     # the score as before the 2025-09 fix
    with pytest.raises(ValueError, match="variant"):
        E.human_filter(agent, expert, "both")


def test_stage2_weights_kernel_and_uniform_fallback():
    np.testing.assert_allclose(E.stage2_weights([0.0, 0.3]), np.array([1, np.exp(-0.09 / 0.2)]) / (1 + np.exp(-0.45)))
    np.testing.assert_allclose(E.stage2_weights([5.0, 6.0, 9.0]), [1 / 3] * 3)     # all vanish
    assert E.stage2_weights([0.0, 5.0])[0] == pytest.approx(1.0)


def test_two_groups_aggregate_as_computed_by_hand():
    # every multiplier 1, so a scene's score is (5 EP + 11) / 16; EP chosen per scene
    rows = [  # stage, group, half, distance, EP
        (1, 0, 0, np.nan, 1.0), (2, 0, 0, 0.0, 0.6), (2, 0, 0, 0.3, 0.2),
        (1, 0, 1, np.nan, 0.4), (2, 0, 1, 4.0, 1.0), (2, 0, 1, 5.0, 0.0),
        (1, 1, 0, np.nan, 0.0), (2, 1, 0, 0.1, 1.0),
        (1, 1, 1, np.nan, 1.0), (2, 1, 1, 0.2, 0.5), (2, 1, 1, 0.2, 1.0), (2, 1, 1, 3.0, 0.0),
    ]
    stage, group, half, distance, ep = (np.array(c) for c in zip(*rows))
    per_scene = {"stage": stage, "group": group, "half": half, "distance": distance,
                 **{f"sub_{m}": (ep if m == "EP" else np.ones(len(rows))) for m in E.SUB_METRICS}}
    s = (5 * ep + 11) / 16
    w = np.exp(-0.09 / 0.2)
    s2 = {(0, 0): (s[1] + w * s[2]) / (1 + w), (0, 1): (s[4] + s[5]) / 2,        # half (0, 1): all vanish
          (1, 0): s[7], (1, 1): (s[9] + s[10] + np.exp(-8.96 / 0.2) * s[11]) / (2 + np.exp(-8.96 / 0.2))}
    s1 = {(0, 0): s[0], (0, 1): s[3], (1, 0): s[6], (1, 1): s[8]}
    groups = [0.5 * (s1[g, 0] * s2[g, 0] + s1[g, 1] * s2[g, 1]) for g in (0, 1)]
    metrics = E.aggregate(per_scene)
    np.testing.assert_allclose(E.group_scores(per_scene), groups)   # what the tables resample
    assert metrics["epdms"] == pytest.approx(100 * np.mean(groups))
    assert metrics["epdms_stage1"] == pytest.approx(100 * np.mean(list(s1.values())))
    assert metrics["epdms_stage2"] == pytest.approx(100 * np.mean(list(s2.values())))
    assert metrics["stage1_EP"] == pytest.approx(100 * np.mean([1.0, 0.4, 0.0, 1.0]))
    assert metrics["stage2_NC"] == pytest.approx(100.0)
    assert metrics["epdms"] != pytest.approx(metrics["epdms_stage1"] * metrics["epdms_stage2"] / 100)
    per_scene["half"] = np.where(np.arange(len(rows)) == 7, 1, half)               # group 1 half 0 loses its candidate
    with pytest.raises(ValueError, match="group 1 half 0"):
        E.aggregate(per_scene)
