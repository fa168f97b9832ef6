"""Where an ensemble's planners lose: per planner, the mean distance (m, over the 6 waypoints and
the scenes) from the expert of the mode it chooses (top score among its command's modes) and of
its nearest mode, and how often the two are the same; on the test scenes and on the first 3 000
training scenes. The training loss rewards the nearest mode and its score; the tables score the
chosen one.

    python results/reference/probes/chosen_vs_nearest_mode.py RUN [RUN ...]    # instrument runs
"""
import sys, numpy as np, torch
from pathlib import Path
from uniuncer_mini.experiment.run import load_model, test_split, datasets
from uniuncer_mini.models.interface import to_batch
torch.set_num_threads(1)
for run in map(Path, sys.argv[1:]):
    cfg, model = load_model(run)
    for split, data in (("test", test_split(cfg, progress=False)), ("train", {k: v[:3000] for k, v in datasets(cfg, progress=False)["planner"].items()})):
        chosen, nearest, agree = [[] for _ in range(3)], [[] for _ in range(3)], [[] for _ in range(3)]
        with torch.no_grad():
            for s in range(0, 3000, 250):
                batch = to_batch(data, slice(s, s + 250), keys=model.batch_keys)
                out = model.planner(**model.planner_inputs(batch))
                i = torch.arange(len(batch["command"])); cmd = batch["command"].long()
                expert = batch["ego_future"][..., :2]
                for m, o in enumerate(out["members"]):
                    traj, logits = o["trajectories"][i, cmd], o["mode_logits"][i, cmd]   # (B, K, T, 2), (B, K)
                    err = (traj - expert[:, None]).norm(dim=-1).mean(-1)                 # (B, K)
                    chosen[m].append(err[i, logits.argmax(-1)].numpy()); nearest[m].append(err.min(-1).values.numpy())
                    agree[m].append((logits.argmax(-1) == err.argmin(-1)).numpy())
        print(run.name, split, " | ".join(f"chosen {np.concatenate(c).mean():.3f} nearest {np.concatenate(n).mean():.3f} agree {np.concatenate(a).mean():.2f}"
                                   for c, n, a in zip(chosen, nearest, agree)), flush=True)
