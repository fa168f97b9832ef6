import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uniuncer_mini.evaluation.metrics import world_statistics
from uniuncer_mini.geometry import box_to_vertices, ego_box_corners, points_in_any_polygon, trajectory_collisions
from uniuncer_mini.world.config import ConfigError, WorldConfig
from uniuncer_mini.world import dataset as world
from uniuncer_mini.world.observe import driving_command
from uniuncer_mini.world.sensor import (CHANNELS, VELOCITY_FOOTPRINT, VELOCITY_HALF_LEVELS, VELOCITY_RANGE,
                                        velocity_from_levels)


def test_same_seed_same_arrays_other_seed_other_scenes():
    a = world.generate(WorldConfig(), 6, seed=5, progress=False)
    b = world.generate(WorldConfig(), 6, seed=5, progress=False, workers=2)
    c = world.generate(WorldConfig(), 6, seed=6, progress=False)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not np.array_equal(a["raster"], c["raster"])
    assert not np.array_equal(a["ego_future"], c["ego_future"])


def test_every_documented_array_is_produced(world500):
    assert set(world.ARRAYS) | {"scene_index"} == set(world500)


def test_command_rule():
    fut = np.zeros((6, 2))
    for lateral_right, expected in ((2.0, 2), (1.99, 1), (-2.0, 0), (-1.99, 1), (5.0, 2), (-7.0, 0)):
        fut[-1] = (15.0, -lateral_right)  # y points left
        assert driving_command(fut) == expected


def test_stored_commands_follow_the_rule(world500):
    rule = [driving_command(f[:, :2]) for f in world500["ego_future"]]
    np.testing.assert_array_equal(world500["command"], rule)
    current = world500["ego_status"][:, -1, :4].argmax(1)
    np.testing.assert_array_equal(current, world500["command"])


def test_stored_vertices_are_the_boxes(world500):
    valid = world500["agent_class"] >= 0
    np.testing.assert_allclose(box_to_vertices(world500["agent_box"][valid]), world500["agent_vertices"][valid], atol=1e-4)


def test_expert_never_collides_with_a_ground_truth_agent(world500):
    fut = world500["ego_future"][:, :, :2]
    valid = (world500["agent_class"] >= 0)[:, :, None].repeat(6, 2)
    hits = trajectory_collisions(fut, world500["agent_future"], world500["agent_size"], valid)
    assert not hits.any(), f"expert collides in scenes {np.flatnonzero(hits.any(1))}"


def test_expert_never_leaves_the_drivable_area(world500):
    for i, (fut, polys, counts) in enumerate(zip(world500["ego_future"], world500["drivable"], world500["drivable_count"])):
        corners = ego_box_corners(fut[:, :2]).reshape(-1, 2)
        inside = points_in_any_polygon(corners, [p[:c] for p, c in zip(polys, counts) if c])
        assert inside.all(), f"scene {i}: expert corner off the drivable area"


@pytest.mark.parametrize("branch", ["agent", "map"])
def test_stored_noise_scale_is_the_one_used(world500, hard200, branch):
    """Maximum-likelihood Laplace scale of (rendered - true) matches the stored scale within 10 %,
    overall (normalised residuals) and within bins of the stored scale."""
    true_key = "agent_vertices" if branch == "agent" else "map_points"
    valid_key = "agent_class" if branch == "agent" else "map_class"
    for data in (world500, hard200):
        valid = data[valid_key] >= 0
        err = (data[f"{branch}_noisy"] - data[true_key])[valid].reshape(-1)
        scale = data[f"{branch}_scale"][valid].reshape(-1)
        assert np.all(scale > 0)
        assert abs(np.mean(np.abs(err / scale)) - 1) < 0.1  # ML scale of standardised residuals is 1
        edges = np.quantile(scale, [0, 0.25, 0.5, 0.75, 1])
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (scale >= lo) & (scale <= hi)
            ml = np.mean(np.abs(err[sel]))          # Laplace MLE of b for a known zero location
            assert abs(ml / np.mean(scale[sel]) - 1) < 0.1, (lo, hi)


def test_measured_velocity_noise_is_the_stated_laplace(world500, hard200):
    """The velocity sensor's error is Laplace with scale velocity_noise x the centre's b: the ML
    scale of the standardised residuals is 1, within 10 %."""
    cfg = WorldConfig()
    for data in (world500, hard200):
        valid = data["agent_class"] >= 0
        err = (data["agent_velocity_measured"] - data["agent_velocity"])[valid].reshape(-1)
        scale = cfg.velocity_noise * data["agent_scale"][..., 4, :][valid].reshape(-1)
        assert abs(np.mean(np.abs(err / scale)) - 1) < 0.1


def test_velocity_channels_hold_each_measured_velocity():
    """Without noise the sensor measures the true velocity. Brute force over every pixel: a pixel
    holds a reading exactly when its centre lies within VELOCITY_FOOTPRINT of a rendered centre
    (agents, phantoms), and then the true velocity of the nearest agent, within half a level."""
    cfg = WorldConfig(noise_mult=0.0)
    data = world.generate(cfg, 20, seed=3, progress=False)
    valid = data["agent_class"] >= 0
    np.testing.assert_array_equal(data["agent_velocity_measured"][valid], data["agent_velocity"][valid])
    first = CHANNELS.index("velocity_x_t0")
    h, w = cfg.grid_shape
    i, j = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    pixel_centre = np.stack([cfg.bev_x[0] + (i + 0.5) * cfg.resolution, cfg.bev_y[0] + (j + 0.5) * cfg.resolution], -1)
    half_level = VELOCITY_RANGE / VELOCITY_HALF_LEVELS / 2
    for s in range(len(valid)):
        assert (data["phantom_kind"][s] < 0).all()                # stage1: every reading is an agent's
        if not valid[s].any():
            assert not data["raster"][s, first:first + 2].any()
            continue
        centres = data["agent_box"][s, valid[s], :2]
        dist = np.linalg.norm(pixel_centre[:, :, None] - centres, axis=-1)        # (H, W, N)
        held = data["raster"][s, first:first + 2]
        near = dist.min(-1) <= VELOCITY_FOOTPRINT
        np.testing.assert_array_equal(held[0] > 0, near)
        read = velocity_from_levels(held[:, near].astype(float)).T
        true = data["agent_velocity"][s, valid[s]][dist[near].argmin(-1)]
        assert np.all(np.abs(read - np.clip(true, -VELOCITY_RANGE, VELOCITY_RANGE)) <= half_level + 1e-9), s


def test_noise_grows_with_range_occlusion_and_hidden_sides(world500):
    valid = world500["agent_class"] >= 0
    scale = world500["agent_scale"][valid].mean(-1)          # (n, 5)
    seen = world500["agent_seen"][valid]
    assert scale[~seen].mean() > 1.5 * scale[seen].mean()
    occluded = world500["agent_occluded"][valid]
    assert occluded.any() and scale[occluded].mean() > scale[~occluded].mean()
    r = np.linalg.norm(world500["agent_vertices"][valid], axis=-1)
    near, far = r < 10, r > 25
    assert scale[far & seen & ~occluded].mean() > scale[near & seen & ~occluded].mean()


def test_stage2_has_flagged_artefacts_and_heavier_noise(world500, hard200):
    assert (hard200["phantom_kind"] >= 0).sum(1).min() >= 1          # every hard scene has a phantom
    assert (world500["phantom_kind"] >= 0).sum() == 0 and world500["agent_artefact"].max() == 0
    assert set(np.unique(hard200["agent_artefact"])) >= {0, 1, 2}
    m1 = world500["map_scale"][world500["map_class"] >= 0].mean()
    m2 = hard200["map_scale"][hard200["map_class"] >= 0].mean()
    assert m2 > 1.5 * m1


def test_default_world_makes_history_misleading(world500):
    stats = world_statistics(world500)
    assert stats["departs_from_cv_share"] >= 0.25
    assert sum(stats["layout_share"].values()) == pytest.approx(1)
    assert all(v > 0.05 for v in stats["layout_share"].values())


def test_tracks_and_history(world500):
    ids = world500["agent_track_id"]
    valid = world500["agent_class"] >= 0
    for row, ok in zip(ids, valid):
        assert len(set(row[ok])) == ok.sum()
    # the current pose of the track history is the current box
    np.testing.assert_allclose(world500["agent_past"][..., -1, :2][valid], world500["agent_box"][..., :2][valid], atol=1e-4)
    np.testing.assert_allclose(world500["ego_past"][:, -1], 0, atol=1e-9)


@pytest.mark.parametrize("field,value,fragment", [
    ("noise_base", -0.1, "noise_base"), ("event_rate", 1.5, "event_rate"), ("occlusion", "true", "occlusion"),
    ("layout_mix", (1, 1), "layout_mix"), ("max_agents", 2.5, "max_agents"), ("resolution", 0.7, "bev_x"),
])
def test_bad_world_config_names_the_field(field, value, fragment):
    with pytest.raises(ConfigError, match=fragment):
        WorldConfig(**{field: value})


def test_unknown_config_key_is_refused():
    with pytest.raises(ConfigError, match="unknown field 'noise'"):
        WorldConfig.from_dict({"noise": 1.0})


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "uniuncer_mini.world.dataset", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize("args,fragment", [
    (["--scenes", "0", "--out", "x.npz"], "--scenes"),
    (["--scenes", "3", "--out", "x.txt"], "--out"),
    (["--scenes", "3", "--split", "stage3", "--out", "x.npz"], "--split"),
    (["--scenes", "three", "--out", "x.npz"], "--scenes"),
    (["--out", "x.npz"], "--scenes"),
])
def test_cli_bad_arguments_exit_2_and_write_nothing(tmp_path, args, fragment):
    res = _cli(*args, cwd=tmp_path)
    assert res.returncode == 2 and fragment in res.stderr
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_config_file(tmp_path):
    (tmp_path / "w.json").write_text('{"noise_base": -1}')
    res = _cli("--scenes", "2", "--out", "x.npz", "--config", "w.json", cwd=tmp_path)
    assert res.returncode == 2 and "noise_base" in res.stderr
    assert not (tmp_path / "x.npz").exists()


def test_cli_writes_dataset_and_picture(tmp_path):
    res = _cli("--scenes", "4", "--seed", "1", "--split", "stage2", "--out", "d.npz", "--plot", "d.png", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    data, meta = world.load(tmp_path / "d.npz")
    assert meta["split"] == "stage2" and data["raster"].shape[0] == 4
    assert (tmp_path / "d.png").stat().st_size > 10_000
    np.testing.assert_array_equal(data["raster"], world.generate(WorldConfig(), 4, 1, "stage2", progress=False)["raster"])


def test_help_documents_every_option():
    out = _cli("--help").stdout
    for opt in ("--scenes", "--seed", "--split", "--out", "--plot", "--workers", "--config"):
        assert opt in out


def test_cache_returns_the_same_dataset_without_generating(monkeypatch):
    first = world.dataset(WorldConfig(), 3, seed=2, progress=False)
    monkeypatch.setattr(world, "generate", lambda *a, **k: pytest.fail("regenerated a cached dataset"))
    second = world.dataset(WorldConfig(), 3, seed=2, progress=False)
    for k in first:
        np.testing.assert_array_equal(first[k], second[k])
    assert WorldConfig().cache_key(2, "stage1", 3) != WorldConfig(noise_base=0.2).cache_key(2, "stage1", 3)


def test_readme_documents_every_array():
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    for name, (shape, meaning) in world.ARRAYS.items():
        assert f"| `{name}` | {shape} | {meaning} |" in readme, name


@pytest.mark.parametrize("along_line", [True, False])
def test_correlated_noise_is_laplace_with_the_copulas_correlation(along_line):
    """Each draw is exactly Laplace(0, b) (Kolmogorov-Smirnov against scipy's Laplace, per b);
    neighbours along a line, or any two vertices of a box, have the Gaussian copula's Spearman
    correlation (6 / pi) asin(rho / 2); rho 0 is the independent draw as before."""
    from scipy import stats

    from uniuncer_mini.world.sensor import draw_noise
    rho, n = 0.8, 20000
    scale = np.broadcast_to(np.array([0.1, 0.5])[None, None, :], (n, 5, 2))
    noise = draw_noise(np.random.default_rng(0), scale, rho, along_line)
    for axis, b in enumerate((0.1, 0.5)):
        assert stats.kstest(noise[:, 2, axis], stats.laplace(scale=b).cdf).pvalue > 0.01
    expected = 6 / np.pi * np.arcsin(rho / 2)
    assert stats.spearmanr(noise[:, 1, 0], noise[:, 2, 0]).statistic == pytest.approx(expected, abs=0.02)
    far = stats.spearmanr(noise[:, 0, 1], noise[:, 4, 1]).statistic   # four steps apart along a line: rho^4
    assert far == pytest.approx(6 / np.pi * np.arcsin((rho ** 4 if along_line else rho) / 2), abs=0.02)
    assert abs(stats.spearmanr(noise[:, 0, 0], noise[:, 0, 1]).statistic) < 0.03     # the axes independent
    np.testing.assert_array_equal(draw_noise(np.random.default_rng(1), scale, 0.0, along_line),
                                  np.random.default_rng(1).laplace(0.0, scale))


def test_element_noise_spread_gives_each_element_a_log_normal_factor_on_b():
    """Same truth; each agent's b is the b of the world without the spread times one factor for all
    its vertices, log-normal with mean 1 and the configured s.d. of the log; its noise is still
    Laplace(0, b); on map elements whose paint cannot wear (road boundaries), the same factor law."""
    from scipy import stats
    spread = 0.7
    plain = world.generate(WorldConfig(), 150, seed=5, progress=False)
    spread_out = world.generate(WorldConfig(element_noise_spread=spread), 150, seed=5, progress=False)
    for k in ("agent_vertices", "map_points", "ego_future", "agent_class"):
        np.testing.assert_array_equal(plain[k], spread_out[k])
    real = plain["agent_class"] >= 0
    ratio = spread_out["agent_scale"][real] / plain["agent_scale"][real]            # (n, 5, 2)
    np.testing.assert_allclose(ratio, ratio[:, :1, :1] * np.ones_like(ratio), rtol=1e-5)
    log_factor = np.log(ratio[:, 0, 0])
    assert log_factor.std() == pytest.approx(spread, rel=0.06)
    assert np.exp(log_factor).mean() == pytest.approx(1.0, abs=0.05)
    noise = (spread_out["agent_noisy"] - spread_out["agent_vertices"])[real] / spread_out["agent_scale"][real]
    assert stats.kstest(noise.ravel(), stats.laplace.cdf).pvalue > 0.01
    boundary = plain["map_class"] == 1
    map_factor = spread_out["map_scale"][boundary][:, 0, 0] / plain["map_scale"][boundary][:, 0, 0]
    assert np.log(map_factor).std() == pytest.approx(spread, rel=0.06)
    with pytest.raises(ConfigError, match="element_noise_spread"):
        WorldConfig(element_noise_spread=-0.1)
