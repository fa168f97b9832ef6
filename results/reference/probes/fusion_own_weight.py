"""Does an element's b reach its own token? The fusion's attention weight on each query's own
element, against the null key and the uniform share, in a finished run with the fusion module
(best.pt; an ensemble's members pooled, test scenes 0..N):

    python results/reference/probes/fusion_own_weight.py RUN [N]

Per branch: the mean weight on the own element's key, on the null key, and the uniform share
1 / (keys), over the kept query elements; and how often the own element gets the largest weight.
"""
import sys

import torch

from uniuncer_mini.experiment.run import load_model, test_split
from uniuncer_mini.models.interface import to_batch

torch.set_num_threads(1)
cfg, model = load_model(sys.argv[1])
n = int(sys.argv[2]) if len(sys.argv) > 2 else 500
test = test_split(cfg, progress=False)
planner = model.planner
members = list(planner.members) if hasattr(planner, "members") else [planner]
for m in members:
    m.fusion.record_weights = True
stats = {}
with torch.inference_mode():
    for start in range(0, n, 50):
        batch = to_batch(test, slice(start, min(start + 50, n)))
        inputs = model.planner_inputs(batch)
        for m in members:
            _, map_keep, _, agent_keep = m.tokens(inputs["perception"])
            for branch, keep in (("map", map_keep), ("agent", agent_keep)):
                if branch not in m.fusion.last_weights:
                    continue
                w = m.fusion.last_weights[branch]                       # (B, N, N + 1), key 0 the null key
                own = torch.diagonal(w[:, :, 1:], dim1=1, dim2=2)       # (B, N)
                keys = keep.sum(1, keepdim=True).expand_as(keep) + 1
                top_is_own = w.argmax(-1) == torch.arange(1, w.shape[1] + 1)
                s = stats.setdefault(branch, {"own": [], "null": [], "uniform": [], "top_is_own": []})
                s["own"].append(own[keep]); s["null"].append(w[..., 0][keep])
                s["uniform"].append(1.0 / keys[keep].float()); s["top_is_own"].append(top_is_own[keep].float())
for branch, s in stats.items():
    print(branch, {k: round(float(torch.cat(v).mean()), 3) for k, v in s.items()}, f"({len(torch.cat(s['own']))} query elements)")
