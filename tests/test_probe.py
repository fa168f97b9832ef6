"""b can be read off the raster: a probe (two conv layers on the 9 x 9 patch around each rendered
vertex, plus its range) learns the world's log b on held-out scenes, so the stored b is what an
ideal observer of the raster could know, and calibration against it is fair."""
import pytest
from scipy import stats

from uniuncer_mini.world.probe import fit_probe, probe_spearman, vertex_patches


def _split(samples, train_scenes=350):
    train = samples["scene"] < train_scenes
    return ({k: v[train] for k, v in samples.items()}, {k: v[~train] for k, v in samples.items()})


@pytest.mark.parametrize("branch, subset, steps", [("agent", "all", 1500), ("agent", "far", 800), ("map", "all", 600)])
def test_a_probe_reads_b_off_the_raster(world500, branch, subset, steps):
    samples = vertex_patches(world500, branch)
    if subset == "far":  # far-side corners: faint evidence, b larger by the hidden-side gain
        samples = {k: v[samples["far"]] for k, v in samples.items()}
    if branch == "map":  # every 4th vertex of a polyline is plenty
        samples = {k: v[::4] for k, v in samples.items()}
    train, test = _split(samples)
    probe = fit_probe(train, steps=steps, batch=128 if branch == "agent" else 256)
    rho = probe_spearman(probe, test)
    range_only = stats.spearmanr(test["range"], test["log_b"]).statistic
    print(f"{branch} {subset}: probe {rho:.3f}, range alone {range_only:.3f}")
    assert rho >= 0.9 and rho > range_only, (rho, range_only)   # the patch tells more than the range
