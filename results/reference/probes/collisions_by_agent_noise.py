"""Do the planners with b collide less where the agents near the ego are seen worst? Test scenes
binned by the largest centre b (mean over the axes), or the largest error of the measured
velocity, among the agents within 20 m of the ego; per bin the collision rate (%, the mean over
the 6 waypoints of per_scene.npz's collisions, seeds pooled) of each run group.

    python results/reference/probes/collisions_by_agent_noise.py   # probe_velocity's world, the runs named below
"""
import json
from pathlib import Path

import numpy as np

from uniuncer_mini.experiment.run import test_split
from uniuncer_mini.experiment.runconfig import RunConfig

REFERENCE = Path(__file__).resolve().parents[1]
GROUPS = {"sensor, fresh noise": ["probe_velocity_fresh_token/runs/sensor_perception_fresh__seed{}".format(s) for s in (0, 1)],
          "+ b in the tokens, fresh noise": ["probe_velocity_fresh_token/runs/sensor_perception_token_b_fresh__seed{}".format(s) for s in (0, 1)],
          "sensor": ["probe_velocity/runs/sensor_perception__seed{}".format(s) for s in range(3)],
          "ground truth": ["probe_longer_gt/runs/gt_perception__seed0"]}
NEAR, QUANTILES = 20.0, [0, 0.5, 0.75, 0.9, 1.0]

first = REFERENCE / GROUPS["sensor, fresh noise"][0]
test = test_split(RunConfig.from_dict(json.loads((first / "config.json").read_text())), progress=False)
centre = test["agent_vertices"][:, :, -1]
near = (test["agent_class"] >= 0) & (np.linalg.norm(centre, axis=-1) < NEAR)
keys = {"largest centre b": test["agent_scale"][:, :, -1].mean(-1),
        "largest velocity error (m/s)": np.linalg.norm(test["agent_velocity_measured"] - test["agent_velocity"], axis=-1)}
for name, value in keys.items():
    key = np.where(near, value, 0).max(1)
    edges = np.quantile(key, QUANTILES)
    print(f"\n{name} of the agents within {NEAR:.0f} m, bins {np.round(edges, 2)}")
    for group, runs in GROUPS.items():
        col = 100 * np.mean([np.load(REFERENCE / r / "per_scene.npz")["collision"].mean(1) for r in runs], 0)
        bins = [col[(key >= lo) & (key <= hi)].mean() for lo, hi in zip(edges[:-1], edges[1:])]
        print(f"{group:32s}", " ".join(f"{b:6.3f}" for b in bins), f"| all {col.mean():.3f}")
