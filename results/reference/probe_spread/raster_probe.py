"""The raster probe of tests/test_probe.py (a small network on the 9 x 9 patch around each rendered
vertex, plus its range) in main's world and with element_noise_spread 0.7, 500 scenes each:

    python results/reference/probe_spread/raster_probe.py
"""
import torch
from scipy import stats
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate
from uniuncer_mini.world.probe import fit_probe, probe_spearman, vertex_patches
torch.set_num_threads(1)
for spread in (0.0, 0.7):
    data = generate(WorldConfig(element_noise_spread=spread), 500, seed=123, progress=False)
    for branch, steps in (("agent", 1500), ("map", 600)):
        s = vertex_patches(data, branch)
        if branch == "map":
            s = {k: v[::4] for k, v in s.items()}
        train = s["scene"] < 350
        tr, te = ({k: v[m] for k, v in s.items()} for m in (train, ~train))
        rho = probe_spearman(fit_probe(tr, steps=steps, batch=128 if branch == "agent" else 256), te)
        print(f"spread {spread} {branch}: probe {rho:.3f}, range alone {stats.spearmanr(te['range'], te['log_b']).statistic:.3f}", flush=True)
