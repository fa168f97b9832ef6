"""The uncertainty analysis' records, reliability and gate weights, against torch.distributions and
direct look-ups in the dataset."""
import numpy as np
import pytest
import torch

from uniuncer_mini.evaluation import analysis
from uniuncer_mini.experiment.train import planning_anchors
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.laplace import pit
from uniuncer_mini.models.model import MiniSparseDrive, ModelConfig
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate
from uniuncer_mini.world.scenario import EVENTS


@pytest.fixture(scope="module")
def hard_scenes():
    return generate(WorldConfig(), 6, seed=3, split="stage2", progress=False)


@pytest.fixture(scope="module")
def model(hard_scenes):
    torch.manual_seed(0)
    cfg = ModelConfig(s_uncer=True, d_uncer=True, uncer_gate=True, gate_target="ego")
    return MiniSparseDrive(cfg, planning_anchors(hard_scenes, 6, 0)).eval()


def test_records_are_the_matched_vertices_with_the_worlds_flags(model, hard_scenes):
    records = analysis.vertex_records(model, hard_scenes, batch_size=4)
    agents = records["agent"]
    n_agents = int((hard_scenes["agent_class"] >= 0).sum())            # every true agent is matched
    assert len(agents) == n_agents * 5 * 2
    laplace = torch.distributions.Laplace(torch.tensor(agents["mu"].to_numpy()), torch.tensor(agents["b"].to_numpy()))
    np.testing.assert_allclose(agents["pit"], laplace.cdf(torch.tensor(agents["y"].to_numpy())).numpy(), atol=1e-6)
    for row in agents.sample(40, random_state=0).itertuples():          # look every field up in the dataset
        s, e, v, a = row.scene, row.element, row.vertex, row.axis
        assert row.y == pytest.approx(hard_scenes["agent_vertices"][s, e, v, a])
        assert row.scale == pytest.approx(hard_scenes["agent_scale"][s, e, v, a])
        flags = {"stage2 artefact": hard_scenes["agent_artefact"][s, e] > 0,
                 "occluded": hard_scenes["agent_occluded"][s, e, v], "far side": not hard_scenes["agent_seen"][s, e, v]}
        assert row.cause == next((name for name, on in flags.items() if on), "range only")
    assert set(records["map"]["cause"]) <= {"worn paint", "occluded", "range only"}


def test_reliability_of_a_calibrated_laplace_is_the_diagonal():
    rng = np.random.default_rng(0)
    mu, b = rng.normal(size=40000), rng.gamma(2.0, 0.3, 40000)
    y = torch.distributions.Laplace(torch.tensor(mu), torch.tensor(b)).sample(torch.Size()).numpy()
    observed = analysis.reliability(pit(mu, b, y))
    np.testing.assert_allclose(observed, analysis.LEVELS, atol=0.01)
    # brute force: the central p interval of Laplace(mu, b) from torch's icdf
    lo = torch.distributions.Laplace(torch.tensor(mu), torch.tensor(b)).icdf(torch.tensor((1 - 0.5) / 2)).numpy()
    inside = np.mean((y >= lo) & (y <= 2 * mu - lo))
    assert analysis.reliability(pit(mu, b, y), np.array([0.5]))[0] == pytest.approx(inside, abs=1e-9)
    overconfident = analysis.reliability(pit(mu, b / 3, y))              # b too small: intervals too narrow
    assert np.all(overconfident[2:] < analysis.LEVELS[2:])


def test_gate_weights_per_scene_and_step(model, hard_scenes):
    weights = analysis.gate_weights(model, hard_scenes, batch_size=4)
    assert weights.shape == (6, 4, 8) and np.all((weights > 0) & (weights < 1))   # T x L: the ego gate
    baseline = MiniSparseDrive(ModelConfig(), model.anchors)
    with pytest.raises(ValueError, match="no uncertainty-aware gate"):
        analysis.gate_weights(baseline, hard_scenes)


def test_gate_weights_of_an_ensemble_are_the_mean_of_its_planners(hard_scenes):
    torch.manual_seed(1)
    cfg = ModelConfig(s_uncer=True, d_uncer=True, uncer_gate=True, gate_target="ego", planner_ensemble=3)
    model = MiniSparseDrive(cfg, planning_anchors(hard_scenes, 6, 0)).eval()
    weights = analysis.gate_weights(model, hard_scenes, batch_size=4)
    inputs = model.planner_inputs(to_batch(hard_scenes, slice(0, 6)))
    members = torch.stack([member(**inputs)["gate"] for member in model.planner.members])
    np.testing.assert_allclose(weights, members.mean(0).detach().numpy(), rtol=1e-5, atol=1e-7)
    assert not np.allclose(members[0].detach().numpy(), members[1].detach().numpy())   # three planners, three gates


def test_the_gate_table_has_each_scenes_weights_event_artefacts_and_scale(model, hard_scenes):
    table = analysis.gate_table(model, {"hard": hard_scenes})
    weights = analysis.gate_weights(model, hard_scenes)
    assert list(table["agent scale"]) == sorted(table["agent scale"])
    for i, row in table.iterrows():     # brute force, scene by scene
        agents = [a for a in range(hard_scenes["agent_class"].shape[1]) if hard_scenes["agent_class"][i, a] >= 0]
        scales = [hard_scenes["agent_scale"][i, a].ravel() for a in agents]
        assert row["agent scale"] == pytest.approx(np.mean(np.concatenate(scales)) if agents else 0.0)
        assert row["event"] == EVENTS[int(hard_scenes["event"][i])]
        assert row["artefacts"] == int((hard_scenes["agent_artefact"][i] > 0).sum() + (hard_scenes["phantom_kind"][i] >= 0).sum())
        np.testing.assert_array_equal(row["weights"], weights[i])
