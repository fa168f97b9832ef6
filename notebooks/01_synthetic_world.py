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
# # 01 · The synthetic world
#
# UniUncer claims that a planner drives better when it knows *how uncertain* its map and agent
# detections are. That claim can only be tested in a world where detections really are uncertain,
# in ways that vary from vertex to vertex. This notebook tours the world the workbench generates:
#
# 1. a scene in bird's-eye view (BEV): map elements, agents, the ego's history and the expert's future;
# 2. what the sensor returns: the raster channels the model sees;
# 3. where the noise comes from: range, occlusion, and the sides of a vehicle that face away;
# 4. the hard `stage2` split with renderer artefacts;
# 5. statistics over many scenes: how often history misleads a planner.
#
# The ego frame is x forward, y to the left; pictures show the ego driving up the page.

# %% tags=["parameters"]
N_STATS = 1000   # scenes for the statistics at the end
SEED = 0         # dataset seed
SCENE = 0        # which scene to tour

# %%
for name, value, kind in (("N_STATS", N_STATS, int), ("SEED", SEED, int), ("SCENE", SCENE, int)):
    if not isinstance(value, kind) or isinstance(value, bool) or value < 0:
        raise ValueError(f"parameter {name} must be a non-negative {kind.__name__}, got {value!r}")
if N_STATS < 10:
    raise ValueError(f"parameter N_STATS must be >= 10, got {N_STATS}")

# %%
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from uniuncer_mini.evaluation.metrics import world_statistics
from uniuncer_mini.geometry import box_corners
from uniuncer_mini.world.config import LAYOUTS, WorldConfig
from uniuncer_mini.world.dataset import ARRAYS, first_scenes, generate
from uniuncer_mini.world.plotting import draw_raster, draw_scene

cfg = WorldConfig()
tour = first_scenes(generate(cfg, SCENE + 1, SEED, progress=False), SCENE + 1)[SCENE]

# %% [markdown]
# ## 1 · A scene in BEV
# Lane dividers (dashed orange), road boundaries (black), pedestrian crossings (purple), stop
# lines whose light is red or yellow (red), the drivable area (grey). Agents are boxes with a heading tick and their 3 s future; the ego is the
# gold box, its 1.5 s history in black and the expert's 3 s future in orange.

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 5))
draw_scene(axes[0], tour, cfg, title="ground truth")
draw_scene(axes[1], tour, cfg, noisy=True, title="map as rendered (red x: worn paint, faint evidence)")
axes[0].legend(fontsize=7, loc="lower left");

# %% [markdown]
# ## 2 · What the sensor returns
# The model never sees the labels, only this raster: map channels for the current frame, and
# agents for the current and three past frames, all in the current ego frame (ego-motion
# compensated). Every vertex leaves evidence whose intensity fades as its noise scale grows: the
# sides of a vehicle that face the ego are bright, its far sides faint, occluded parts and worn
# paint fainter still; a blob marks each centre. Stop lines appear in channel 3 while their light
# is red or yellow. The last two channels are a velocity sensor (Doppler-like, as a radar grid
# has): over the pixels within 1.5 m of each agent's rendered centre, its measured vx and vy as
# a level 1..255 over -16..+16 m/s (128 for an agent standing; 0 where there is no reading), so
# one pixel under a detection reads its velocity. Positions alone cannot tell what an agent is
# doing now: the world's cars brake and turn between frames, so even their true past centres
# miss the current velocity by 0.4-0.8 m/s.

# %%
fig, axes = plt.subplots(4, 4, figsize=(11, 11))
draw_raster(axes, tour, cfg)
for ax in axes.ravel()[len(tour["raster"]):]:
    ax.axis("off")
fig.tight_layout()

# %% [markdown]
# Every array of a dataset, its shape per scene and its meaning:

# %%
pd.DataFrame([(k, s, m) for k, (s, m) in ARRAYS.items()], columns=["array", "shape", "meaning"]).set_index("array")

# %% [markdown]
# ## 3 · Where the noise comes from
# Each rendered vertex is drawn from a Laplace distribution around the true one, with a scale `b`
# per vertex and axis that the dataset stores. `b` grows with range, is multiplied up where the
# ray from the ego is blocked by another agent, and again on the far corners of a vehicle (of a
# body at least 2 pixels wide: a pedestrian is one blob). `WorldConfig.noise_mult` scales it all.

# %%
data = generate(cfg, N_STATS, SEED, progress=False)
valid = data["agent_class"] >= 0
scale = data["agent_scale"][valid].mean(-1).ravel()
rng_m = np.linalg.norm(data["agent_vertices"][valid], axis=-1).ravel()
seen = data["agent_seen"][valid].ravel()
occl = data["agent_occluded"][valid].ravel()
fig, ax = plt.subplots(figsize=(7, 4))
for mask, label, colour in ((seen & ~occl, "seen side", "tab:blue"), (~seen & ~occl, "far side (hidden)", "tab:orange"),
                            (occl, "occluded", "tab:red")):
    ax.scatter(rng_m[mask], scale[mask], s=3, alpha=0.4, label=f"{label} ({mask.mean():.0%})", color=colour)
ax.set(xlabel="range from the ego (m)", ylabel="Laplace scale b (m)", title="agent vertex noise scale")
ax.legend(markerscale=4);

# %% [markdown]
# A close look at one vehicle: the true corners, where the sensor put them, and a box of ±b per
# axis around each. The corners on the sides facing the ego are tight; the far corners are not.

# %%
dist = np.where(valid, np.linalg.norm(data["agent_box"][..., :2], axis=-1), np.inf)
vehicle = valid & (data["agent_class"] <= 1) & (data["agent_seen"][..., :4].sum(-1) <= 3) & (dist > 8)
i, a = np.argwhere(vehicle)[0]
box, true_v = data["agent_box"][i, a], data["agent_vertices"][i, a]
noisy_v, b, seen_v = data["agent_noisy"][i, a], data["agent_scale"][i, a], data["agent_seen"][i, a]
fig, ax = plt.subplots(figsize=(5, 5))
c = box_corners(*box)
ax.fill(-c[:, 1], c[:, 0], alpha=0.2, color="tab:blue")
for k in range(5):
    colour = "tab:green" if seen_v[k] else "tab:red"
    ax.add_patch(plt.Rectangle((-noisy_v[k, 1] - b[k, 1], noisy_v[k, 0] - b[k, 0]), 2 * b[k, 1], 2 * b[k, 0],
                               fill=False, color=colour))
    ax.plot(-true_v[k, 1], true_v[k, 0], "k+")
    ax.plot(-noisy_v[k, 1], noisy_v[k, 0], "o", color=colour)
ax.annotate("to the ego", xy=(-box[1] * 0.9, box[0] * 0.9), xytext=(-box[1], box[0]),
            arrowprops=dict(arrowstyle="->"), fontsize=8)
ax.set_aspect("equal")
ax.set_title("true (+) and rendered (o) vertices, ±b boxes\ngreen: facing the ego, red: far side", fontsize=9);

# %% [markdown]
# ## 4 · The hard split
# `stage2` scenes, like Navhard's synthetic second stage, carry artefacts a renderer could produce:
# phantom objects with no label (magenta, dotted), smeared agents (motion-blur ghosts in the
# raster), duplicated agents, heavier noise, and an ego that starts off its lane centre.

# %%
hard = first_scenes(generate(cfg, 4, SEED, split="stage2", progress=False), 4)
fig, axes = plt.subplots(2, 4, figsize=(13, 7))
for k, s in enumerate(hard):
    draw_scene(axes[0, k], s, cfg, noisy=True)
    img = s["raster"][7].astype(float)
    axes[1, k].imshow(img, origin="lower", cmap="magma", extent=(cfg.bev_y[0], cfg.bev_y[1], cfg.bev_x[0], cfg.bev_x[1]))
    axes[1, k].invert_xaxis()
    kinds = s["phantom_kind"][s["phantom_kind"] >= 0]
    axes[1, k].set_title(f"vehicles_t0: {np.sum(kinds == 0)} phantom, {np.sum(kinds == 1)} duplicate, "
                         f"{np.sum(s['agent_artefact'] == 1)} smeared", fontsize=7)
fig.tight_layout()

# %% [markdown]
# ## 5 · Statistics: does history mislead?
# If the expert always continued at constant velocity, a planner could copy its own history and
# score well; the gate of UniUncer would have nothing to learn. Here the expert brakes for
# cut-ins, lead vehicles, pedestrians and lights, and turns, so its 3 s waypoint often lies more
# than 1 m from the constant-velocity extrapolation.

# %%
stats = world_statistics(data)
fig, axes = plt.subplots(1, 2, figsize=(10, 3))
pd.Series(stats["layout_share"]).plot.bar(ax=axes[0], title="layout mix", rot=0)
pd.Series(stats["command_share"]).plot.bar(ax=axes[1], title="driving command mix", rot=0)
print(f"{stats['scenes']} scenes; expert departs from constant velocity by > 1 m at 3 s in "
      f"{stats['departs_from_cv_share']:.1%} of scenes")
pd.DataFrame({"L2 (m), ST-P3 convention": stats["cv_l2_stp3"], "L2 (m), per step": stats["cv_l2_step"]}).T.round(3)
