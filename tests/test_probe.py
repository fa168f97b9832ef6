"""b can be read off the raster: a probe (two conv layers on the 9 x 9 patch around each rendered
vertex, plus its range) learns the world's log b on held-out scenes, so the stored b is what an
ideal observer of the raster could know, and calibration against it is fair."""
import pytest
from scipy import stats

from uniuncer_mini.probe import fit_probe, probe_spearman, vertex_patches


def _split(samples, train_scenes=350):
    train = samples["scene"] < train_scenes
    return ({k: v[train] for k, v in samples.items()}, {k: v[~train] for k, v in samples.items()})


@pytest.mark.parametrize("branch, subset, floor", [("agent", "all", 0.9), ("agent", "far", 0.85), ("map", "all", 0.9)])
def test_a_probe_reads_b_off_the_raster(world500, branch, subset, floor):
    samples = vertex_patches(world500, branch)
    if subset == "far":  # far-side corners: faint evidence, b larger by the hidden-side gain
        samples = {k: v[samples["far"]] for k, v in samples.items()}
    train, test = _split(samples)
    probe = fit_probe(train, steps=2000 if subset == "all" else 800, batch=256 if subset == "all" else 128)
    rho = probe_spearman(probe, test)
    range_only = stats.spearmanr(test["range"], test["log_b"]).statistic
    assert rho >= floor and rho > range_only, (rho, range_only)   # the patch tells more than the range
