# ---
# jupyter:
#   jupytext:
#     notebook_metadata_filter: -jupytext.text_representation.jupytext_version,-jupytext.text_representation.format_version
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 02 · One batch through UniUncer-mini, cell by cell
#
# The full model (all three modules on) on a mini SparseDrive:
#
# 1. the BEV encoder and the perception decoders;
# 2. the **Laplace head** (`uniuncer_mini/models/laplace.py`): every map and agent vertex as
#    Laplace(mu, b), drawn as ellipses, and b against the world's true noise scale;
# 3. the **uncertainty fusion** (`uniuncer_mini/models/fusion.py`): which uncertainty features each query
#    attends to;
# 4. the **uncertainty-aware gate** (`uniuncer_mini/models/gate.py`): how much history each scene keeps;
# 5. the planner's modes for the expert's command.
#
# A model has to be trained for the pictures to mean anything: give `RUN_DIR` a finished run folder
# (for example one of `python -m uniuncer_mini.experiment.run ... --out DIR`), or leave it empty and the
# notebook trains one with `PRESET` (the `quick` preset takes about a minute).

# %% tags=["parameters"]
RUN_DIR = ""                 # a finished run folder (config.json, best.pt); empty: train one now
PRESET = "quick"             # preset of the model trained when RUN_DIR is empty
OUT = "../results/notebooks/02_model"  # where that model goes
SEED = 0                     # seed of that model
BATCH = 4                    # test scenes in the batch
SCENE = 0                    # the scene drawn in detail (index into the batch)

# %%
for _name, _value in (("SEED", SEED), ("BATCH", BATCH), ("SCENE", SCENE)):
    if not isinstance(_value, int) or isinstance(_value, bool) or _value < 0:
        raise ValueError(f"parameter {_name} must be a non-negative int, got {_value!r}")
if not 0 <= SCENE < BATCH:
    raise ValueError(f"parameter SCENE must be < BATCH={BATCH}, got {SCENE}")
if not isinstance(RUN_DIR, str):
    raise ValueError(f"parameter RUN_DIR must be a folder path (str), got {RUN_DIR!r}")

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch

from uniuncer_mini.experiment.run import datasets, load_model, run_experiment
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.models.model import CURRENT_CHANNELS
from uniuncer_mini.models.planner import AGENT_CLASSES, MAP_CLASSES
from uniuncer_mini.world.dataset import first_scenes
from uniuncer_mini.world.observe import COMMANDS
from uniuncer_mini.world.plotting import draw_plan, draw_scene, draw_uncertainty

if not RUN_DIR:
    run_experiment(RunConfig(preset=PRESET, seed=SEED, s_uncer=True, d_uncer=True, uncer_gate=True, out=OUT))
    RUN_DIR = OUT
cfg, model = load_model(RUN_DIR)
fusion = model.planner.fusion
if fusion is not None:
    fusion.record_weights = True  # keep the attention weights for section 3
if not (cfg.s_uncer and cfg.d_uncer and cfg.uncer_gate):
    print(f"note: {RUN_DIR} has s_uncer={cfg.s_uncer}, d_uncer={cfg.d_uncer}, uncer_gate={cfg.uncer_gate}; "
          "cells of the modules it lacks are skipped")
test = datasets(cfg, progress=False)["test"]
batch = to_batch(test, slice(0, BATCH))
scene = first_scenes(test, BATCH)[SCENE]
world = cfg.world_config()

# %% [markdown]
# ## 1 · Shapes, stage by stage
# The encoder sees the current frame (4 map channels, vehicles and vulnerable road users at t)
# and the vehicle channels of t-1 and t-2, from which the agent head estimates each agent's
# velocity; all four frames reach the planner through the temporal features, which the gate
# weighs. The planner reads one token per map element and per agent: its vertices, class
# probabilities and velocity, plus its decoder query (`uniuncer_mini/models/planner.py`).

# %%
with torch.no_grad():
    raster = batch["raster"]
    tokens, fine = model.encoder(raster[:, CURRENT_CHANNELS])
    agent_queries, reference, objectness = model.agent_proposals(fine)
    temporal = model._temporal(raster)
    out = model(batch)
shapes = {
    "raster (B, 14, H, W)": raster.shape, "BEV tokens (B, 8x8, d)": tokens.shape,
    "fine features for proposals": fine.shape, "agent proposals (B, Q_a, d)": agent_queries.shape,
    "temporal features (B, N_tq, T, d)": temporal.shape, "map queries (B, Q_m, d)": out["map_query"].shape,
    "map mu (B, Q_m, 20, 2)": out["map_mu"].shape, "map b": out["map_b"].shape if out["map_b"] is not None else None,
    "agent box (B, Q_a, 5)": out["agent_box"].shape, "agent vertices mu (B, Q_a, 5, 2)": out["agent_vertices"].shape,
    "agent b": out["agent_b"].shape if out["agent_b"] is not None else None,
    "agent velocity (B, Q_a, 2)": out["agent_velocity"].shape,
    "gate": out["gate"].shape if out["gate"] is not None else None,
    "trajectories (B, 3 cmd, K, 6, 2)": out["trajectories"].shape, "mode logits (B, 3, K)": out["mode_logits"].shape,
}
pd.DataFrame({"shape": {k: tuple(v) if v is not None else "-" for k, v in shapes.items()}})

# %% [markdown]
# ## 2 · The Laplace head: mu and b of every vertex
# Left: the true scene. Right: the detections (class not "no object"), each vertex with an
# ellipse of half-axes b per axis. The world made far, occluded and hidden vertices noisier; a
# calibrated head draws them larger.

# %%
i = SCENE
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 5))
draw_scene(ax0, scene, world, title="truth")
draw_scene(ax1, scene, world, title="predicted vertices, ellipses = b")
keep_map = (out["map_logits"][i].argmax(-1) < MAP_CLASSES).numpy()
keep_agent = (out["agent_logits"][i].argmax(-1) < AGENT_CLASSES).numpy()
if out["map_b"] is not None:
    draw_uncertainty(ax1, out["map_mu"][i][keep_map].numpy(), out["map_b"][i][keep_map].numpy(), "tab:purple")
if out["agent_b"] is not None:
    k = model.agent_vertex_count
    draw_uncertainty(ax1, out["agent_vertices"][i][keep_agent][:, -k:].numpy(), out["agent_b"][i][keep_agent].numpy(),
                     "tab:red")
fig.tight_layout()
plt.show()

# %%
from uniuncer_mini.models.matching import gather_matched

fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
for ax, branch in zip(axes, ("map", "agent")):
    if out[f"{branch}_b"] is None:
        ax.set_title(f"{branch}: deterministic head (no b)")
        continue
    b_i, q_i, _, (true,) = gather_matched(out[f"{branch}_matches"], batch[f"{branch}_scale"])
    pred = out[f"{branch}_b"][b_i, q_i]
    if branch == "agent":
        true = true[:, -pred.shape[1]:]
    ax.scatter(true.flatten(), pred.flatten(), s=3, alpha=0.4)
    top = float(true.max())
    ax.plot([0, top], [0, top], "k--", lw=1, label="b = true scale")
    ax.set_xlabel("world's true noise scale (m)")
    ax.set_ylabel("predicted b (m)")
    ax.set_title(f"{branch} vertices of matched predictions")
    ax.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 3 · Uncertainty fusion: attention from queries to uncertainty features
# Row q: how much query q draws from the uncertainty feature of each element (columns), in scene
# `SCENE`. Detected elements are marked on the axes.

# %%
if fusion is not None:
    branches = list(fusion.last_weights)
    fig, axes = plt.subplots(1, len(branches), figsize=(5 * len(branches), 4), squeeze=False)
    for ax, branch in zip(axes[0], branches):
        w = fusion.last_weights[branch][i].numpy()[:, 1:]  # column 0 is the null key
        im = ax.imshow(w, cmap="viridis")
        keep = keep_map if branch == "map" else keep_agent
        ax.set_yticks(np.flatnonzero(keep))
        ax.set_xticks(np.flatnonzero(keep))
        ax.tick_params(labelsize=6)
        ax.set_title(f"{branch} fusion attention (rows: queries)")
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ## 4 · The uncertainty-aware gate
# One weight per history step (t-3 .. t) for each scene of the batch (or, with
# `gate_target="ego"`, an 8 x 4 matrix over ego-status features and steps).

# %%
if out["gate"] is not None:
    g = out["gate"].numpy()
    if g.ndim == 2:
        pd.DataFrame(g, columns=["t-3", "t-2", "t-1", "t"]).plot.bar(figsize=(8, 3), title="gate per scene", ylim=(0, 1))
    else:
        plt.imshow(g[i].T, vmin=0, vmax=1, cmap="viridis")
        plt.yticks(range(8), ["left", "straight", "right", "unknown", "vx", "vy", "ax", "ay"])
        plt.xticks(range(4), ["t-3", "t-2", "t-1", "t"])
        plt.colorbar()
        plt.title("ego-status gate")
    plt.show()

# %% [markdown]
# ## 5 · The planner's modes
# All K modes of the expert's command, faded by their score; the chosen plan in cyan, the expert
# in orange.

# %%
fig, axes = plt.subplots(1, BATCH, figsize=(3.3 * BATCH, 3.6), squeeze=False)
for j, (ax, s) in enumerate(zip(axes[0], first_scenes(test, BATCH))):
    c = int(s["command"])
    draw_scene(ax, s, world, title=f"command {COMMANDS[c]}")
    plan = model.select_plan({k: v[j:j + 1] for k, v in out.items() if k in ("trajectories", "mode_logits")},
                             batch["command"][j:j + 1])[0]
    draw_plan(ax, plan.numpy(), out["trajectories"][j, c].numpy(), out["mode_logits"][j, c].numpy())
fig.tight_layout()
plt.show()
