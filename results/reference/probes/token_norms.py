"""How much the norms of a planner's map and agent tokens vary (what a LayerNorm on the tokens
would erase), over the kept elements of the first N test scenes, the first planner of the run's
ensemble (best.pt):

    python results/reference/probes/token_norms.py RUN [N]
"""
import sys

import numpy as np
import torch
from scipy.stats import spearmanr

from uniuncer_mini.experiment.run import load_model, test_split
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
cfg, model = load_model(sys.argv[1])
n = int(sys.argv[2]) if len(sys.argv) > 2 else 200
batch = to_batch(test_split(cfg, progress=False), slice(0, n))
planner = model.planner.members[0] if hasattr(model.planner, "members") else model.planner
with torch.inference_mode():
    perception = model.planner_inputs(batch)["perception"]
    map_t, map_keep, agent_t, agent_keep = planner.tokens(perception)
for name, tokens, keep, vertices in (("map", map_t, map_keep, perception["map_points"]),
                                     ("agent", agent_t, agent_keep, perception["agent_vertices"])):
    norms = tokens.norm(dim=-1)[keep].numpy()
    distance = vertices.mean(-2).norm(dim=-1)[keep].numpy()
    print(f"{name}: token norm mean {norms.mean():.2f}, coefficient of variation {norms.std() / norms.mean():.2f}, "
          f"10th-90th percentile {np.quantile(norms, 0.1):.2f}-{np.quantile(norms, 0.9):.2f}, "
          f"Spearman with the element's distance {spearmanr(norms, distance)[0]:.2f}")
