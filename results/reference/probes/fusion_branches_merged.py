"""Both fusion branches in one call, against the module's one call per branch: the same weights
(the module's, each branch's stacked), the same outputs; median seconds of a batch-1 forward pass
(inference) and of a batch-32 forward + backward (a planner training step's share), interleaved,
one thread, 24 map elements of 20 vertices and 20 agents of 5 as in the model:

    python results/reference/probes/fusion_branches_merged.py

The merged call lays the branches side by side, (B, branches, N, d), each padded to the longer
one, and runs each layer of both as one broadcast product; issue 11 suggests it for the full
model's batch-1 latency.
"""
import time

import numpy as np
import torch
import torch.nn.functional as F

from uniuncer_mini.models.fusion import UncertaintyFusion

torch.set_num_threads(1)
torch.manual_seed(0)
D, HEADS = 64, 4
fusion = UncertaintyFusion(D, ("map", "agent"), HEADS)
names = ("map", "agent")
# (branches, in, out) weights and (branches, 1, out) biases of the three attention projections and the norm
stacked = {layer: (torch.stack([getattr(fusion.combine[n], layer).weight.T for n in names]).detach(),
                   torch.stack([getattr(fusion.combine[n], layer).bias for n in names])[:, None].detach())
           for layer in ("query", "key_value", "out")}
norm = (torch.stack([fusion.norm[n].weight for n in names])[:, None].detach(),
        torch.stack([fusion.norm[n].bias for n in names])[:, None].detach())


def inputs(B: int) -> dict:
    g = torch.Generator().manual_seed(1)
    return {"map": (torch.randn(B, 24, D, generator=g), torch.randn(B, 24, 20, 2, generator=g) * 10,
                    torch.rand(B, 24, 20, 2, generator=g) + 0.1, torch.rand(B, 24, generator=g) > 0.3),
            "agent": (torch.randn(B, 20, D, generator=g), torch.randn(B, 20, 5, 2, generator=g) * 10,
                      torch.rand(B, 20, 5, 2, generator=g) + 0.1, torch.rand(B, 20, generator=g) > 0.3)}


def per_branch(x: dict) -> list:
    return [fusion(n, *x[n]) for n in names]


def merged(x: dict) -> list:
    (qm, mum, bm, km), (qa, mua, ba, ka) = x["map"], x["agent"]
    B, M, A = len(qm), qm.shape[1], qa.shape[1]
    N, Vm, Va = max(M, A), mum.shape[2], mua.shape[2]
    mu = torch.cat([mum.flatten(1, 2), mua.flatten(1, 2)], 1)
    b = torch.cat([bm.flatten(1, 2), ba.flatten(1, 2)], 1)
    h = fusion.vertex_layer(torch.cat([mu / 10, torch.log(b.clamp_min(1e-6))], -1))
    pooled = torch.cat([h[:, :M * Vm].unflatten(1, (M, Vm)).amax(-2), h[:, M * Vm:].unflatten(1, (A, Va)).amax(-2)], 1)
    e = fusion.element_layer(F.relu(pooled))
    zeros, null = h.new_zeros(B, N + 1, D), torch.ones(B, 1, dtype=torch.bool)
    keys = torch.cat([zeros[:, :1], e[:, :M], zeros[:, :N - M], zeros[:, :1], e[:, M:], zeros[:, :N - A]], 1)
    mask = torch.cat([null, km, km.new_zeros(B, N - M), null, ka, ka.new_zeros(B, N - A)], 1).view(B * 2, 1, 1, N + 1)
    q_in = torch.cat([qm, zeros[:, :N - M], qa, zeros[:, :N - A]], 1).view(B, 2, N, D)
    (wq, bq), (wkv, bkv), (wo, bo) = stacked["query"], stacked["key_value"], stacked["out"]
    q = (q_in @ wq + bq).view(B * 2, N, HEADS, -1).transpose(1, 2)
    k, v = (keys.view(B, 2, N + 1, D) @ wkv + bkv).view(B * 2, N + 1, 2, HEADS, -1).permute(2, 0, 3, 1, 4)
    attended = F.scaled_dot_product_attention(q, k, v, attn_mask=mask).transpose(1, 2).reshape(B, 2, N, D)
    out = F.layer_norm(q_in + attended @ wo + bo, (D,)) * norm[0] + norm[1]
    return [out[:, 0, :M], out[:, 1, :A]]


def timed(fns: dict, repeats: int) -> dict:
    seconds = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            seconds[name].append(time.perf_counter() - t0)
    return {name: float(np.median(s)) for name, s in seconds.items()}


one, batch = inputs(1), inputs(32)
with torch.inference_mode():
    for a, b in zip(per_branch(one), merged(one)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    inference = timed({"per branch": lambda: per_branch(one), "merged": lambda: merged(one)}, 3000)
for tensor in (batch["map"][0], batch["agent"][0]):
    tensor.requires_grad_(True)
for layer in stacked.values():
    for p in layer:
        p.requires_grad_(True)
training = timed({"per branch": lambda: sum(o.square().sum() for o in per_branch(batch)).backward(),
                  "merged": lambda: sum(o.square().sum() for o in merged(batch)).backward()}, 60)
for label, result, unit in (("batch-1 forward", inference, 1e6), ("batch-32 forward + backward", training, 1e3)):
    print(f"{label}: per branch {unit * result['per branch']:.0f}, merged {unit * result['merged']:.0f} "
          f"{'us' if unit == 1e6 else 'ms'} (ratio {result['merged'] / result['per branch']:.3f})")
