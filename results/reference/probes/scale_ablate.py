"""What a trained planner that reads the true b does with it: its test metrics with the b it was
trained on, with every vertex's b replaced by the branch's typical b (the geometric mean over
real elements: no information), and with b shuffled between test scenes (the same spread, no
information). A planner that uses b loses when b is taken away; one whose b pathway is noise does not.
With --train, the same on the first 3 000 of its training scenes: a planner that learned those
scenes by their b loses more there than on the test scenes.

    python results/reference/probes/scale_ablate.py [--train] RUN [RUN ...]    # runs with token_scale, s_uncer or d_uncer
"""
import sys
import numpy as np
import torch
from pathlib import Path
from uniuncer_mini.experiment.run import datasets, load_model, test_split
from uniuncer_mini.evaluation.evaluate import evaluate
torch.set_num_threads(1)
TRAINING_SCENES = 3000
train = sys.argv[1:2] == ["--train"]
for run in map(Path, sys.argv[1 + train:]):
    cfg, model = load_model(run)
    if train:
        test = {k: v[:TRAINING_SCENES] for k, v in datasets(cfg, progress=False)["planner"].items()}
    else:
        test = test_split(cfg, progress=False)
    variants = {"true b": test}
    typical, shuffled = dict(test), dict(test)
    order = np.random.default_rng(0).permutation(len(test["map_scale"]))
    for key, cls in (("map_scale", "map_class"), ("agent_scale", "agent_class")):
        real = test[cls] >= 0
        typical[key] = np.where(real[..., None, None], np.exp(np.log(test[key][real]).mean()), test[key]).astype(test[key].dtype)
        # another scene's b, slot by slot, kept only where this scene has an element (padding keeps b = 0)
        shuffled[key] = np.where(real[..., None, None], np.maximum(test[key][order], test[key][real].min()), test[key]).astype(test[key].dtype)
    variants.update({"typical b": typical, "shuffled b": shuffled})
    for name, data in variants.items():
        m, _ = evaluate(model, data, speed=False)
        print(f"{run.name}: {name}: L2 {m['l2_avg']:.3f}, col {m['col_avg']:.3f}", flush=True)
