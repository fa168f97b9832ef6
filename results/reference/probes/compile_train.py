"""One training step of the quick full model (batch 32), eager against torch.compile'd, medians
of 8, and the compile time:

    python results/reference/probes/compile_train.py
"""
import time, numpy as np, torch
from uniuncer_mini.experiment.run import build_model, datasets
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.losses import losses
torch.set_num_threads(1)
torch.manual_seed(0)
cfg = RunConfig(preset="quick", s_uncer=True, d_uncer=True, uncer_gate=True)
data = datasets(cfg, progress=False)
batch = to_batch(data["train"], slice(0, 32))
def make():
    torch.manual_seed(0)
    m = build_model(cfg, data["train"]).train()
    return m, torch.optim.AdamW(m.parameters(), lr=1e-4)
eager, opt_e = make()
comp, opt_c = make()
comp_fwd = torch.compile(comp)
def step(model, fwd, opt):
    terms = losses(model, fwd(batch), batch)
    opt.zero_grad(); sum(terms.values()).backward(); opt.step()
t0 = time.perf_counter(); step(comp, comp_fwd, opt_c); step(comp, comp_fwd, opt_c); print("compile s", round(time.perf_counter() - t0, 1), flush=True)
te, tc = [], []
for _ in range(8):
    t0 = time.perf_counter(); step(eager, eager, opt_e); te.append(time.perf_counter() - t0)
    t0 = time.perf_counter(); step(comp, comp_fwd, opt_c); tc.append(time.perf_counter() - t0)
print("eager %.3f s compiled %.3f s ratio %.2f" % (np.median(te), np.median(tc), np.median(tc) / np.median(te)))
