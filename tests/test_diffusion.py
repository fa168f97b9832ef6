"""mini DiffusionDrive: the truncated-diffusion arithmetic against closed forms, the BEV sampling
against a linear field, the cascade's loss against the terms by hand, the anchors, inference and training noise."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from uniuncer_mini.experiment.train import trajectory_anchors
from uniuncer_mini.models import diffusion as D
from uniuncer_mini.models.losses import WEIGHTS, planning_terms


def test_the_schedule_is_scaled_linear_and_its_noise_matches_the_reference_figures():
    abar = D.alphas_cumprod()
    betas = 1 - abar / torch.cat([abar.new_ones(1), abar[:-1]])
    np.testing.assert_allclose([betas[0], betas[-1]], [1e-4, 0.02], rtol=1e-9)
    np.testing.assert_allclose(betas.sqrt().numpy(), np.linspace(1e-2, np.sqrt(0.02), 1000), rtol=1e-9)
    half_range = D.SCALE.double()
    # REFERENCE.md section 8: about 0.9 m (x) / 0.7 m (y) of noise at t = 8, 2.7 / 2.2 m at t = 49
    np.testing.assert_allclose((1 - abar[8]).sqrt() * half_range, [0.9, 0.7], atol=0.1)
    np.testing.assert_allclose((1 - abar[49]).sqrt() * half_range, [2.7, 2.2], atol=0.15)


def test_one_diffused_unit_is_half_of_diffusiondrives_odometry_range():
    xy = torch.tensor([[56.9 / 2, 23.0], [-10.0, 1.0]])
    np.testing.assert_allclose(D.normalise(xy)[0], [1, 1], atol=1e-6)
    np.testing.assert_allclose(D.denormalise(D.normalise(xy)), xy, atol=1e-5)


@pytest.mark.parametrize("t", [0, 1, 8, 10, 49])
def test_a_ddim_step_given_the_true_clean_sample_lands_on_the_same_noise_one_step_earlier(t):
    abar = D.alphas_cumprod()
    g = torch.Generator().manual_seed(t)
    x0, eps = torch.randn(4, 20, 6, 2, generator=g, dtype=torch.float64), torch.randn(4, 20, 6, 2, generator=g, dtype=torch.float64)
    x_t = D.add_noise(x0, eps, torch.full((4,), t), abar)
    np.testing.assert_allclose(x_t, abar[t].sqrt() * x0 + (1 - abar[t]).sqrt() * eps)
    expected = x0 if t == 0 else D.add_noise(x0, eps, torch.full((4,), t - 1), abar)
    np.testing.assert_allclose(D.ddim_step(x0, t, x_t, abar), expected, atol=1e-12)


def test_bev_sampling_reads_a_linear_field_at_the_waypoints():
    layer = D.CascadeLayer(d=4, heads=1, horizon=3, bev=True)
    layer.bev_project = torch.nn.Identity()
    torch.nn.init.zeros_(layer.bev_weights.weight), torch.nn.init.zeros_(layer.bev_weights.bias)  # uniform weights
    centre, half = torch.tensor([12.0, 0.0]), torch.tensor([24.0, 24.0])
    n = 8
    cell = (torch.arange(n) + 0.5) / n * 2 - 1                        # cell centres in [-1, 1]
    rows, cols = torch.meshgrid(cell, cell, indexing="ij")           # rows along x, columns along y
    bev = torch.stack([rows * half[0] + centre[0], cols * half[1] + centre[1], rows * 0, rows * 0])[None]
    waypoints = torch.tensor([[[[0.0, -5.0], [10.0, 3.0], [20.0, 8.0]], [[5.0, 5.0], [6.0, -6.0], [25.0, 0.0]]]])
    sampled = layer.sample_bev(torch.zeros(1, 2, 4), waypoints, bev, centre, half).detach()
    np.testing.assert_allclose(sampled[0, :, :2], waypoints[0].mean(1), atol=1e-4)


def test_the_cascade_loss_is_the_sum_of_each_layers_terms_by_hand():
    g = torch.Generator().manual_seed(0)
    anchors = torch.randn(3, 20, 6, 2, generator=g)
    future = torch.randn(5, 6, 3, generator=g)
    batch = {"command": torch.tensor([0, 1, 2, 1, 0]), "ego_future": future}
    layers = [{"trajectories": torch.randn(5, 3, 20, 6, 2, generator=g), "mode_logits": torch.randn(5, 3, 20, generator=g)}
              for _ in range(2)]
    out = {**layers[-1], "layers": layers, "prior": torch.zeros(5, 6, 2)}
    terms = planning_terms(anchors, out, batch)
    c, i = batch["command"], torch.arange(5)
    best = (anchors[c] - future[:, None, :, :2]).norm(dim=-1).mean(-1).argmin(-1)   # the command's nearest anchor
    reg = sum((layer["trajectories"][i, c, best] - future[..., :2]).abs().mean() for layer in layers)
    cls = sum(F.cross_entropy(layer["mode_logits"][i, c], best) for layer in layers)
    np.testing.assert_allclose(float(terms["plan_reg"]), WEIGHTS["plan_reg"] * float(reg), rtol=1e-6)
    np.testing.assert_allclose(float(terms["plan_cls"]), WEIGHTS["plan_cls"] * float(cls), rtol=1e-6)


def test_trajectory_anchors_with_as_many_anchors_as_experts_are_their_departures_from_constant_velocity():
    rng = np.random.default_rng(0)
    data = {"ego_future": rng.normal(size=(5, 6, 3)).astype(np.float32) * 5,
            "ego_status": rng.normal(size=(5, 4, 8)).astype(np.float32)}
    anchors = trajectory_anchors(data, 5, seed=0)
    assert anchors.shape == (3, 5, 6, 2) and torch.equal(anchors[0], anchors[2])
    t = 0.5 * np.arange(1, 7)
    departures = data["ego_future"][..., :2] - data["ego_status"][:, -1, None, 4:6] * t[None, :, None]
    found = sorted(map(tuple, anchors[0].flatten(1).numpy().round(3)))
    np.testing.assert_allclose(found, sorted(map(tuple, departures.reshape(5, -1).round(3))), atol=2e-3)


def test_inference_is_deterministic_and_training_draws_a_timestep_below_the_truncation(monkeypatch):
    anchors = torch.randn(3, 20, 6, 2)
    planner = D.DiffusionPlanner(anchors, d=16, heads=2)
    p = {"map_points": torch.randn(2, 4, 20, 2), "map_prob": torch.full((2, 4, 5), 0.2),
         "agent_vertices": torch.randn(2, 3, 5, 2), "agent_prob": torch.full((2, 3, 6), 1 / 6),
         "agent_velocity": torch.randn(2, 3, 2)}
    status = torch.randn(2, 4, 8)
    planner.eval()
    a, b = planner(p, status), planner(p, status)
    assert torch.equal(a["trajectories"], b["trajectories"]) and a["trajectories"].shape == (2, 3, 20, 6, 2)
    seen = []
    monkeypatch.setattr(D.DiffusionPlanner, "cascade", lambda self, w, t, *rest: seen.append(t) or
                        [(w, w.new_zeros(w.shape[:2]))] * 2)
    planner.train()
    for _ in range(20):
        planner(p, status)
    t = torch.cat(seen)
    assert t.min() >= 0 and t.max() < D.TRUNCATION and len(t.unique()) > 5
