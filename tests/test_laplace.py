"""The Laplace head and scores against torch.distributions.Laplace and Monte Carlo."""
import numpy as np
import pytest
import torch

from uniuncer_mini.models import laplace


def test_nll_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mu, y = torch.randn(1000, generator=g) * 3, torch.randn(1000, generator=g) * 3
    b = torch.rand(1000, generator=g) * 2 + 1e-3
    reference = -torch.distributions.Laplace(mu, b).log_prob(y)
    torch.testing.assert_close(laplace.nll(mu, b, y), reference, rtol=1e-5, atol=1e-5)


def test_crps_matches_monte_carlo():
    rng = np.random.default_rng(0)
    for mu, b, y in ((0.0, 1.0, 0.3), (2.0, 0.2, 1.1), (-1.0, 3.0, 4.0)):
        x, x2 = rng.laplace(mu, b, 400_000), rng.laplace(mu, b, 400_000)
        monte_carlo = np.mean(np.abs(x - y)) - 0.5 * np.mean(np.abs(x - x2))
        assert laplace.crps(mu, b, y) == pytest.approx(monte_carlo, rel=0.01, abs=0.003)
    t = laplace.crps(torch.tensor(0.0), torch.tensor(1.0), torch.tensor(0.3))
    assert float(t) == pytest.approx(laplace.crps(0.0, 1.0, 0.3))


def test_pit_matches_torch_cdf():
    mu, b, y = np.array([0.0, 1.0, -2.0]), np.array([1.0, 0.5, 2.0]), np.array([0.5, 0.0, -2.0])
    reference = torch.distributions.Laplace(torch.tensor(mu), torch.tensor(b)).cdf(torch.tensor(y)).numpy()
    np.testing.assert_allclose(laplace.pit(mu, b, y), reference, atol=1e-12)


@pytest.mark.parametrize("activation", laplace.SCALE_ACTIVATIONS)
def test_scales_strictly_positive(activation):
    raw = torch.tensor([-1e4, -100.0, -10.0, 0.0, 10.0, 1e4])
    b = laplace.positive_scale(raw, activation)
    assert torch.all(b > 0) and torch.all(torch.isfinite(b))
    if activation == "clamp":
        assert b.min() == pytest.approx(laplace.CLAMP_MIN) and b.max() == pytest.approx(5.0)


def test_head_shapes_and_deterministic_variant():
    head = laplace.LaplaceHead(16, n_loc=6, n_vertices=5, laplace=True)
    loc, b = head(torch.randn(3, 7, 16))
    assert loc.shape == (3, 7, 6) and b.shape == (3, 7, 5, 2) and torch.all(b > 0)
    loc, b = laplace.LaplaceHead(16, 6, 5, laplace=False)(torch.randn(3, 7, 16))
    assert loc.shape == (3, 7, 6) and b is None


def test_calibrated_data_scores_nominal_coverage():
    rng = np.random.default_rng(1)
    b = rng.uniform(0.1, 2.0, 200_000)
    mu = rng.normal(0, 5, b.size)
    y = mu + rng.laplace(0, b)
    s = laplace.scores(mu, b, y, true_scale=b)
    assert s["cov50"] == pytest.approx(0.5, abs=0.005)
    assert s["cov90"] == pytest.approx(0.9, abs=0.005)
    assert s["miscal"] < 0.005
    assert s["spearman"] == pytest.approx(1.0)
    # over-confident predictions (b halved) under-cover and score a worse NLL
    worse = laplace.scores(mu, b / 2, y)
    assert worse["cov50"] < 0.4 and worse["nll"] > s["nll"] and worse["miscal"] > 0.05


@pytest.mark.parametrize("true_factor", [0.5, 2.0])
def test_recalibration_finds_the_factor_that_makes_b_calibrated(true_factor):
    """y drawn from Laplace(mu, true_factor x b): the fitted factor is true_factor (within the
    grid's step), and b times it scores nominal coverage, by the PIT's own count."""
    rng = np.random.default_rng(2)
    b = rng.uniform(0.1, 2.0, 200_000)
    mu = rng.normal(0, 5, b.size)
    y = mu + rng.laplace(0, true_factor * b)
    factor = laplace.recalibration_factor(mu, b, y)
    assert factor == pytest.approx(true_factor, rel=0.02)
    u = laplace.pit(mu, factor * b, y)
    assert laplace.coverage(u, 0.5) == pytest.approx(0.5, abs=0.01)
    assert laplace.coverage(u, 0.9) == pytest.approx(0.9, abs=0.01)


def test_recalibration_balances_two_levels_a_laplace_cannot_both_meet():
    """Errors a mixture (most small, a tenth large): no one factor meets 50 % and 90 %; the fitted
    one is the brute-force minimiser of the larger miss over the same grid."""
    rng = np.random.default_rng(3)
    b = np.full(100_000, 1.0)
    y = np.where(rng.random(b.size) < 0.9, rng.laplace(0, 0.5, b.size), rng.laplace(0, 5.0, b.size))
    mu = np.zeros_like(y)

    def worst_miss(s):
        u = laplace.pit(mu, s * b, y)
        return max(abs(laplace.coverage(u, 0.5) - 0.5), abs(laplace.coverage(u, 0.9) - 0.9))
    brute = min(laplace.RECALIBRATION_FACTORS, key=worst_miss)
    assert worst_miss(laplace.recalibration_factor(mu, b, y)) == pytest.approx(worst_miss(brute), abs=1e-4)
    assert worst_miss(brute) > 0.02


def test_joint_recalibration_is_the_least_worst_miss_over_both_splits():
    """Two splits whose errors need factors 0.5 and 2 (b the same on both): the joint factor is the
    brute-force minimiser, over the grid, of the worst miss over both splits and both levels, by
    the PIT's own count; it lies between the two, and one split alone gives its own factor."""
    rng = np.random.default_rng(4)
    b = rng.uniform(0.1, 2.0, 40_000)
    mu = rng.normal(0, 5, b.size)
    splits = [(mu, b, mu + rng.laplace(0, f * b)) for f in (0.5, 2.0)]

    def worst_miss(s):
        us = [laplace.pit(m, s * bb, y) for m, bb, y in splits]
        return max(abs(laplace.coverage(u, p) - p) for u in us for p in (0.5, 0.9))
    brute = min(laplace.RECALIBRATION_FACTORS, key=worst_miss)
    joint = laplace.joint_recalibration_factor(splits)
    assert worst_miss(joint) == pytest.approx(worst_miss(brute), abs=1e-4)
    assert 0.5 < joint < 2.0
    assert laplace.joint_recalibration_factor(splits[:1]) == laplace.recalibration_factor(*splits[0])


def test_the_sensor_b_target_is_l1_of_mu_plus_the_nll_of_the_sensor_error_and_is_least_at_its_scale():
    """b_target "sensor" (losses._vertex_term): L1 of mu against the truth plus the Laplace NLL of
    the sensor's error under Laplace(0, b), as torch.distributions computes it; over one b for
    draws of Laplace(0, s), the term is least at their mean |error| (the scale's maximum
    likelihood estimate), brute force over a grid of b."""
    from uniuncer_mini.models.losses import _vertex_term
    g = torch.Generator().manual_seed(1)
    mu, target = torch.randn(40, 5, 2, generator=g), torch.randn(40, 5, 2, generator=g)
    b = torch.rand(40, 5, 2, generator=g) + 0.05
    error = torch.distributions.Laplace(0.0, 0.4).sample((40, 5, 2))
    reference = (mu - target).abs().mean() - torch.distributions.Laplace(torch.zeros_like(b), b).log_prob(error).mean()
    torch.testing.assert_close(_vertex_term(mu, b, target, error), reference)
    torch.testing.assert_close(_vertex_term(mu, b, target), laplace.nll(mu, b, target).mean())  # the paper's target
    grid = torch.linspace(0.05, 1.5, 2901)
    terms = torch.stack([_vertex_term(mu, torch.full_like(mu, s), target, error) for s in grid])
    assert float(grid[terms.argmin()]) == pytest.approx(float(error.abs().mean()), abs=1e-3)
