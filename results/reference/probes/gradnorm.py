"""The instrument planner on the sensor (none) or with the fusion of the true b (b): loss and the
gradient norm before clipping, every 100 steps for 600 steps at a constant learning rate:

    python results/reference/probes/gradnorm.py none|b
"""
import sys, numpy as np, torch
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.experiment.run import datasets, build_model
from uniuncer_mini.models.interface import to_batch
torch.set_num_threads(1)
flags = dict(s_uncer=True, d_uncer=True) if sys.argv[1] == "b" else {}
extra = dict(kv.split("=") for kv in sys.argv[2:])
cfg = RunConfig(preset="paper", perception="sensor", seed=0, **flags, **extra)
data = datasets(cfg, progress=False)
torch.manual_seed(0)
model = build_model(cfg, data["train"])
train = data["planner"]
opt = torch.optim.AdamW(model.planner.parameters(), lr=2e-3, weight_decay=1e-2)
g = torch.Generator().manual_seed(0)
norms, losses = [], []
step = 0
for epoch in range(2):
    for idx in torch.randperm(len(train["raster"]), generator=g).split(32):
        batch = to_batch(train, idx.numpy(), "cpu")
        out = model(batch)
        loss = sum(model.loss_terms(out, batch).values())
        opt.zero_grad(); loss.backward()
        n = torch.nn.utils.clip_grad_norm_(model.planner.parameters(), 5.0)
        opt.step(); norms.append(n.item()); losses.append(loss.item()); step += 1
        if step % 100 == 0:
            per = {name: p.grad.norm().item() for name, p in model.planner.named_parameters() if p.grad is not None}
            top = sorted(per.items(), key=lambda kv: -kv[1])[:4]
            print(step, "loss %.3f" % np.mean(losses[-100:]), "gradnorm med %.2f max %.2f clipped %.2f" % (np.median(norms[-100:]), max(norms[-100:]), np.mean(np.array(norms[-100:]) > 5)), [(k, round(v, 2)) for k, v in top], flush=True)
        if step >= 600: sys.exit()
