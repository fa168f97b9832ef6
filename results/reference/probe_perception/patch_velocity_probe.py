"""How well does a patch CNN read an agent's velocity from the raster when it knows exactly where
the agent is? A small CNN (the model's AgentPatch design) on a patch around each true agent centre
of the paper preset's planner scenes, regressing the true velocity (L1), scored on the test scenes:

    python results/reference/probe_perception/patch_velocity_probe.py FRAMES PATCH RESOLUTION SCENES EPOCHS [--keypoints] [--velocity-channels]

FRAMES: 3 (t0, t-1, t-2: what the model's motion patch sees) or 4 (also t-3); PATCH: pixels per
side; RESOLUTION: metres per patch pixel; --keypoints adds spatial-softmax keypoints at full
resolution (sub-pixel positions) to the strided features; --velocity-channels adds the velocity
sensor's two channels (dataset format 4). Prints the mean error norm (m/s) over
all agents, cars, and agents faster than 3 m/s."""
import math
import sys
import time

import torch
from torch import nn

from uniuncer_mini.experiment.run import datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.model import BEV_CENTRE, BEV_HALF

frames, patch, resolution, scenes, epochs = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
keypoints = "--keypoints" in sys.argv
channels = [7, 11, 6, 10, 5, 9, 4, 8][:2 * frames] + ([12, 13] if "--velocity-channels" in sys.argv else [])  # vehicles, vulnerable at t0, t-1, t-2, t-3
torch.set_num_threads(1)
torch.manual_seed(0)
data = datasets(RunConfig(preset="paper"), progress=False)
steps = (torch.arange(patch) - patch // 2) * resolution
offsets = torch.stack(torch.meshgrid(steps, steps, indexing="ij"), -1)   # (P, P, 2) metres, rows along x


def agent_patches(split, n):
    raster = torch.as_tensor(split["raster"][:n]).float() / 255
    cls = torch.as_tensor(split["agent_class"][:n])
    b, a = torch.nonzero(cls >= 0, as_tuple=True)
    centre = torch.as_tensor(split["agent_box"][:n])[b, a, :2]
    out = []
    for s in range(0, len(b), 512):
        grid = ((centre[s:s + 512, None, None] + offsets - BEV_CENTRE) / BEV_HALF).flip(-1)
        out.append(nn.functional.grid_sample(raster[b[s:s + 512]][:, channels], grid, align_corners=False))
    return torch.cat(out), torch.as_tensor(split["agent_velocity"][:n])[b, a], cls[b, a]


class VelocityNet(nn.Module):
    def __init__(self):
        super().__init__()
        side = math.ceil(math.ceil(patch / 2) / 2)
        self.cnn = nn.Sequential(nn.Conv2d(len(channels), 16, 3, stride=2, padding=1), nn.ReLU(),
                                 nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten(),
                                 nn.Linear(32 * side * side, 64))
        self.key = nn.Sequential(nn.Conv2d(len(channels), 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 16, 3, padding=1),
                                 nn.ReLU(), nn.Conv2d(16, 16, 1)) if keypoints else None
        self.head = (nn.Sequential(nn.ReLU(), nn.Linear(64 + 32, 64), nn.ReLU(), nn.Linear(64, 2)) if keypoints
                     else nn.Sequential(nn.ReLU(), nn.Linear(64, 2)))

    def forward(self, x):
        features = [self.cnn(x)]
        if self.key is not None:  # expected offsets (in 5 m) under 16 softmax maps
            features.append((self.key(x).flatten(2).softmax(-1) @ offsets.reshape(-1, 2) / 5.0).flatten(1))
        return self.head(torch.cat(features, -1)) * 10.0  # m/s


x_train, v_train, _ = agent_patches(data["planner"], scenes)
x_test, v_test, c_test = agent_patches(data["test"], 500)
net = VelocityNet()
optimiser = torch.optim.AdamW(net.parameters(), 2e-3, weight_decay=1e-2)
schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, 2e-3, total_steps=epochs * -(-len(x_train) // 128))
t0 = time.time()
for _ in range(epochs):
    for index in torch.randperm(len(x_train)).split(128):
        loss = (net(x_train[index]) - v_train[index]).abs().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
with torch.no_grad():
    error = (net(x_test) - v_test).norm(dim=-1)
print(f"frames {frames} patch {patch} x {resolution} m keypoints {keypoints} velocity channels {'--velocity-channels' in sys.argv}: {len(x_train)} training agents, "
      f"error all {error.mean():.3f} cars {error[c_test == 0].mean():.3f} "
      f"faster than 3 m/s {error[v_test.norm(dim=-1) > 3].mean():.3f} m/s ({time.time() - t0:.0f} s)")
q = torch.tensor([0.25, 0.5, 0.75, 0.9])
print("quantiles 0.25 / 0.5 / 0.75 / 0.9: cars", error[c_test == 0].quantile(q).numpy().round(3), "all", error.quantile(q).numpy().round(3))
