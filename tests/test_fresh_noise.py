"""fresh_noise: the instrument sensor's noise drawn anew in every training batch, against the
world's own draw and scipy's Laplace, and its wiring; b_jitter, the training-time jitter of the
true b, against scipy's normal."""
import numpy as np
import pytest
import torch
from scipy.stats import kstest, ks_2samp, laplace, norm

from uniuncer_mini.experiment import run
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.planner import dataset_perception, jitter_scale, laplace_noise, redraw_sensor_noise
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate

VELOCITY_NOISE = 2.0


@pytest.fixture(scope="module")
def batch():
    data = generate(WorldConfig(velocity_noise=VELOCITY_NOISE), 40, seed=3, workers=1, progress=False)
    return to_batch(data, slice(0, 40))


def test_laplace_noise_is_scipys_laplace_finite_and_zero_at_scale_zero():
    torch.manual_seed(0)
    scale = torch.tensor([0.0, 0.7]).repeat(20_000)
    draws = laplace_noise(scale)
    assert torch.equal(draws[scale == 0], torch.zeros(20_000))
    assert kstest(draws[scale > 0].numpy(), laplace(scale=0.7).cdf).pvalue > 1e-3
    # an inverse CDF of torch.rand met u = 0 (log 0) about once in 2^24 draws: a run died of it
    assert torch.isfinite(laplace_noise(torch.full((4_000_000,), 0.5))).all()


def test_a_redraw_is_distributed_as_the_worlds_draw_and_keeps_the_rest(batch):
    """Oracle: the world's stored draw. Its residuals over b and the redraw's come from one distribution."""
    torch.manual_seed(1)
    stored = dataset_perception(batch, "sensor", with_scale=True)
    fresh = redraw_sensor_noise(stored, batch, VELOCITY_NOISE)
    cases = {"map_points": (batch["map_points"], batch["map_scale"]),
             "agent_vertices": (batch["agent_vertices"], batch["agent_scale"]),
             "agent_velocity": (batch["agent_velocity"], VELOCITY_NOISE * batch["agent_scale"][..., -1, :])}
    for key, (truth, scale) in cases.items():
        real = scale > 0
        world, redrawn = ((x - truth)[real] / scale[real] for x in (stored[key], fresh[key]))
        assert ks_2samp(world.numpy(), redrawn.numpy()).pvalue > 1e-3, key
        assert torch.equal(fresh[key][~real], truth[~real])  # padding stays where it is
        assert not torch.equal(fresh[key], stored[key])
    for key in ("map_prob", "agent_prob", "map_b", "agent_b"):
        assert fresh[key] is stored[key]


def test_only_training_steps_of_a_fresh_noise_row_see_a_redraw(batch):
    cfg = RunConfig(preset="smoke", perception="sensor", d_uncer=True, fresh_noise=True, world={"velocity_noise": VELOCITY_NOISE})
    model = run.build_model(cfg, anchors=torch.zeros(3, 6, 6, 2))
    assert {"map_points", "map_scale", "agent_vertices", "agent_scale", "agent_velocity"} <= set(model.planning_keys)
    stored = model.planner_inputs(batch)["perception"]
    model.eval()
    assert torch.equal(model(batch)["planner_inputs"]["perception"]["agent_vertices"], stored["agent_vertices"])
    model.train()
    first, second = (model(batch)["planner_inputs"]["perception"]["agent_vertices"] for _ in range(2))
    assert not torch.equal(first, stored["agent_vertices"]) and not torch.equal(first, second)
    plain = run.build_model(RunConfig(preset="smoke", perception="sensor"), anchors=torch.zeros(3, 6, 6, 2)).train()
    assert torch.equal(plain(batch)["planner_inputs"]["perception"]["agent_vertices"], stored["agent_vertices"])


def test_a_fresh_noise_run_trains_both_stages_and_repeats_itself(tmp_path):
    metrics = [run.run_experiment(RunConfig(preset="smoke", perception="sensor", fresh_noise=True, epochs=1, planner_epochs=1,
                                            out=str(tmp_path / str(k))), progress=False) for k in range(2)]
    assert metrics[0]["l2_avg"] == metrics[1]["l2_avg"] and np.isfinite(metrics[0]["l2_avg"])


def test_a_jittered_b_is_the_true_b_times_a_lognormal_factor_and_keeps_the_rest(batch):
    torch.manual_seed(2)
    stored = dataset_perception(batch, "sensor", with_scale=True)
    jittered = jitter_scale(stored, 0.3)
    for key in ("map_b", "agent_b"):
        real = stored[key] > 0
        assert kstest(torch.log(jittered[key][real] / stored[key][real]).numpy(), norm(scale=0.3).cdf).pvalue > 1e-3, key
        assert torch.equal(jittered[key][~real], stored[key][~real])  # padding keeps b = 0
    for key in ("map_points", "agent_vertices", "agent_velocity", "map_prob", "agent_prob"):
        assert jittered[key] is stored[key]


def test_only_training_steps_of_a_b_jitter_row_read_a_jittered_b(batch):
    cfg = RunConfig(preset="smoke", perception="sensor", token_scale=True, b_jitter=0.3)
    model = run.build_model(cfg, anchors=torch.zeros(3, 6, 6, 2))
    true_b = model.planner_inputs(batch)["perception"]["agent_b"]
    model.eval()
    assert torch.equal(model(batch)["planner_inputs"]["perception"]["agent_b"], true_b)
    model.train()
    read = model(batch)["planner_inputs"]["perception"]
    assert not torch.equal(read["agent_b"], true_b)
    assert torch.equal(read["agent_vertices"], model.planner_inputs(batch)["perception"]["agent_vertices"])  # no fresh_noise
