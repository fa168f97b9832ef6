"""The first stage's shift augmentation against the world's own renderer: a scene shifted by whole
pixels is the scene rendered that many pixels over."""
import numpy as np
import pytest
import torch

from uniuncer_mini.experiment import run
from uniuncer_mini.experiment.augment import POSITION_KEYS, draw_shifts, shift_raster, shift_scenes
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate
from uniuncer_mini.world.sensor import Raster


def rendered(cfg, points, a, b, offset):
    r = Raster(cfg)
    r.points(0, points + offset, np.linspace(0.3, 1.0, len(points)))
    r.segments(1, a + offset, b + offset, 0.8, 0.2)
    return r.render(2)


@pytest.mark.parametrize("shift", [(0, 0), (2, -3), (-1, 4), (3, 3)])
def test_a_shifted_raster_is_the_scene_rendered_that_many_pixels_over(shift):
    """Points and segments well inside the BEV, rendered at their place and moved by shift pixels
    in the world: shift_raster of the first is the second, bit for bit."""
    cfg = WorldConfig()
    rng = np.random.default_rng(0)
    points = rng.uniform((-6, -18), (30, 18), (12, 2))
    a, b = rng.uniform((-6, -18), (30, 18), (5, 2)), rng.uniform((-6, -18), (30, 18), (5, 2))
    there = rendered(cfg, points, a, b, np.array(shift) * cfg.resolution)
    here = rendered(cfg, points, a, b, 0.0)
    moved = shift_raster(torch.as_tensor(here[None]).float(), np.array([shift]))[0].numpy()
    np.testing.assert_array_equal(moved, there)


def test_shift_scenes_moves_the_raster_and_the_real_slots_and_leaves_the_ego_and_the_padding():
    cfg = WorldConfig()
    batch = to_batch(generate(cfg, 3, seed=5, progress=False), slice(0, 3))
    shifts = np.array([[1, -2], [0, 0], [-3, 2]])
    out = shift_scenes(batch, shifts, cfg.resolution)
    for k in range(3):
        torch.testing.assert_close(out["raster"][k:k + 1], shift_raster(batch["raster"][k:k + 1], shifts[k:k + 1]))
        for key, class_key in POSITION_KEYS.items():
            real = batch[class_key][k] >= 0
            moved = out[key][k][real][..., :2] - batch[key][k][real][..., :2]
            torch.testing.assert_close(moved, torch.tensor(shifts[k] * cfg.resolution, dtype=moved.dtype).expand_as(moved))
            torch.testing.assert_close(out[key][k][~real], batch[key][k][~real])        # padding as it was
            torch.testing.assert_close(out[key][k][..., 2:], batch[key][k][..., 2:])    # sizes, headings as they were
    for key in set(batch) - set(POSITION_KEYS) - {"raster"}:
        torch.testing.assert_close(out[key], batch[key])
    assert out["raster"][0, :, :1].sum() == 0 and out["raster"][0, :, :, -2:].sum() == 0  # what came in is empty


def test_draw_shifts_repeats_for_the_same_step_and_spans_the_range():
    a, b = draw_shifts(3, 17, 500, 2), draw_shifts(3, 17, 500, 2)
    np.testing.assert_array_equal(a, b)
    assert set(np.unique(a)) == {-2, -1, 0, 1, 2}
    assert not np.array_equal(a, draw_shifts(3, 18, 500, 2))


def test_a_run_with_shifted_scenes_is_deterministic_and_trains_on_other_scenes():
    cfg = RunConfig(preset="smoke", s_uncer=True, d_uncer=True, epochs=1, planner_epochs=0, shift_augment=2)
    first, again = (run.run_experiment(cfg, progress=False) for _ in range(2))
    plain = run.run_experiment(RunConfig(**{**cfg.to_dict(), "shift_augment": 0}), progress=False)
    assert first["l2_avg"] == again["l2_avg"] and first["map_nll"] == again["map_nll"]
    assert first["map_nll"] != plain["map_nll"]
