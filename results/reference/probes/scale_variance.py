"""var(log b) of the agents' centres and of the map vertices in cached test worlds (3 000 stage1
scenes, seed 2): main's world against element_noise_spread 0.7 (probe_spread), after the sweeps
have generated them:

    UNIUNCER_CACHE=.cache/worlds python results/reference/probes/scale_variance.py
"""
import numpy as np

from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import dataset

for spread in (0.0, 0.7):
    data = dataset(WorldConfig(element_noise_spread=spread), 3000, seed=2, progress=False)
    agents = np.log(data["agent_scale"][data["agent_class"] >= 0][:, 4, 0])
    vertices = np.log(data["map_scale"][data["map_class"] >= 0][..., 0])
    print(f"element_noise_spread {spread}: var(log b) agent centres {agents.var():.3f}, map vertices {vertices.var():.3f}")
