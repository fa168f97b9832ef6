"""The raster read around each predicted vertex (models.evidence): what it samples, that the model
starts as the paper's head with it, that it can learn b from how faint evidence is, and its config."""
import itertools

import pytest
import torch
from scipy.stats import spearmanr

from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.experiment.train import planning_anchors
from uniuncer_mini.models.evidence import MAP_EVIDENCE_CHANNELS, VertexEvidence
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.laplace import nll, positive_scale
from uniuncer_mini.models.model import MiniSparseDrive, ModelConfig
from uniuncer_mini.world.config import ConfigError, WorldConfig
from uniuncer_mini.world.dataset import generate
from uniuncer_mini.world.sensor import CHANNELS

CFG = WorldConfig()


def _pixel_centres(i, j):
    return torch.stack([CFG.bev_x[0] + (i + 0.5) * CFG.resolution, CFG.bev_y[0] + (j + 0.5) * CFG.resolution], -1).float()


def test_vertex_patches_are_the_raster_pixels_around_each_vertex():
    """With every vertex on a pixel centre, the bilinear patch is exactly the raster's pixels
    around it (rows along x, columns along y), read by index; off the raster it is 0."""
    reader = VertexEvidence(MAP_EVIDENCE_CHANNELS)
    raster = torch.rand(2, len(CHANNELS), *CFG.grid_shape)
    i = torch.tensor([[[30, 5, 0], [12, 40, 63]], [[1, 2, 3], [60, 61, 62]]])   # (B, N, V) pixel rows
    j = torch.tensor([[[20, 60, 0], [33, 2, 63]], [[4, 5, 6], [7, 8, 9]]])
    patches = reader.patches(raster, _pixel_centres(i, j))                          # (B, N, V, C P P)
    half = VertexEvidence.PATCH // 2
    padded = torch.nn.functional.pad(raster[:, MAP_EVIDENCE_CHANNELS], (half, half, half, half))
    for b, n, v in itertools.product(range(2), range(2), range(3)):
        r, c = i[b, n, v], j[b, n, v]
        torch.testing.assert_close(patches[b, n, v], padded[b, :, r:r + 2 * half + 1, c:c + 2 * half + 1].flatten())


def test_the_readers_start_as_the_papers_heads():
    """Zero-initialised, the readers move no map vertex and change no b: the model's perception
    is what the same weights give without them (the paper's heads)."""
    scenes = generate(CFG, 8, seed=3, progress=False)   # at least 6: the planner's 6 anchors
    torch.manual_seed(0)
    model = MiniSparseDrive(ModelConfig(s_uncer=True, d_uncer=True, scale_evidence="patch", map_refine=True),
                            planning_anchors(scenes, 6, 0)).eval()
    raster = to_batch(scenes, slice(0, 4))["raster"]
    with torch.no_grad():
        with_readers = model._perceive(raster)
        model.map_evidence = model.agent_evidence = None
        without = model._perceive(raster)
    for key in ("map_mu", "map_b", "agent_vertices", "agent_b"):
        torch.testing.assert_close(with_readers[key], without[key])


def test_a_reader_learns_b_from_how_faint_the_evidence_is():
    """The world fades a vertex's evidence as 1 / b: a reader trained on NLL of Laplace samples
    recovers the order of b from patches alone (same position everywhere), which the query of
    the paper's head cannot see."""
    torch.manual_seed(0)
    n = 256
    scale = torch.exp(torch.empty(n).uniform_(-2.5, 0.5))                          # 0.08 .. 1.6 m
    brightness = torch.clamp(0.2 / scale, 0.05, 1.0)
    raster = torch.zeros(n, len(MAP_EVIDENCE_CHANNELS), *CFG.grid_shape)       # the channels the reader reads
    raster[:, 0, 30, 20] = brightness                                               # one pixel of evidence each
    vertex = _pixel_centres(torch.tensor(30), torch.tensor(20)).expand(n, 1, 1, 2)
    reader = VertexEvidence(MAP_EVIDENCE_CHANNELS)
    optimiser = torch.optim.Adam(reader.parameters(), lr=1e-2)
    for _ in range(200):
        error = torch.distributions.Laplace(0.0, scale[:, None]).sample((1,))[0].expand(n, 2)
        b = positive_scale(reader(raster, vertex)[:, 0, 0])
        loss = nll(torch.zeros_like(error), b, error).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        b = positive_scale(reader(raster, vertex)[:, 0, 0, 0])
    assert spearmanr(b.numpy(), scale.numpy()).statistic > 0.9


@pytest.mark.parametrize("fields, named", [
    (dict(scale_evidence="patch"), "scale_evidence"),
    (dict(scale_evidence="patch", perception="sensor", s_uncer=True), "scale_evidence"),
    (dict(map_refine=True, perception="sensor"), "map_refine"),
])
def test_a_reader_without_what_it_reads_is_refused(fields, named):
    with pytest.raises(ConfigError, match=named):
        RunConfig(**fields)
    RunConfig(scale_evidence="patch", d_uncer=True, map_refine=True)
