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
# # 05 · Uncertainty against the truth
#
# The paper can only show its uncertainty in pictures: nuScenes does not know how noisy each
# vertex really was. This world does. Every vertex the sensor renders is drawn from
# Laplace(true vertex, b) with a b the world stores, and the world also says *why* b is large
# there: range, an agent in the way (occlusion), the far side of a vehicle, worn paint, or a
# stage2 rendering artefact (smears and duplicates, with phantoms beside them). So we can ask of a
# trained UniUncer model what the paper could not:
#
# 1. **Is b calibrated?** Reliability diagrams (observed against nominal coverage of central
#    intervals) and PIT histograms, per branch (map, agents) and per split (stage1, hard).
# 2. **Does b follow the world's noise, and for which causes?** b against the true scale, cause by cause.
# 3. **What does the gate do?** Its weight per history step against how hard the scene is.
# 4. **What does it look like?** Hard-split scenes with ±b ellipses around the predicted vertices.
# 5. **Where does knowing b change the plan?** Scenes where UniUncer's plan and the baseline's
#    differ most, with the expert's, and which is closer.
#
# Give `RUN_DIR` a finished full-model run (the reference `main` sweep's `full__seed0` by default;
# checkpoints are not committed, so that folder needs the sweep to have run here) and
# `BASELINE_DIR` a baseline run on the same test scenes; leave both empty and the notebook trains
# both with `PRESET`.

# %% tags=["parameters"]
RUN_DIR = "../results/reference/main/runs/full__seed0"          # a finished run with Laplace heads; empty: train one
BASELINE_DIR = "../results/reference/main/runs/baseline__seed0"  # a finished baseline run; empty: train one
PRESET = "quick"             # preset of the models trained when a folder is empty
OUT = "../results/notebooks/05_uncertainty"  # where those models go
SEED = 0                     # seed of those models
SCENES = 300                 # test scenes per split scored here (the first of each split)
SHOW = 3                     # hard-split scenes drawn with their b

# %%
import json
from pathlib import Path

for _name, _value, _least in (("SEED", SEED, 0), ("SCENES", SCENES, 1), ("SHOW", SHOW, 1)):
    if not isinstance(_value, int) or isinstance(_value, bool) or _value < _least:
        raise ValueError(f"parameter {_name} must be an int >= {_least}, got {_value!r}")
for _name, _value in (("RUN_DIR", RUN_DIR), ("BASELINE_DIR", BASELINE_DIR), ("OUT", OUT)):
    if not isinstance(_value, str):
        raise ValueError(f"parameter {_name} must be a folder path (str), got {_value!r}")
    if _name != "OUT" and _value and not (Path(_value) / "best.pt").exists():
        raise ValueError(f"parameter {_name}: {_value} has no best.pt (checkpoints are not committed: run the sweep "
                         "here first, or leave it empty to train a model now)")

# %%
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from scipy import stats

from uniuncer_mini.evaluation import analysis
from uniuncer_mini.experiment.run import hard_split, load_model, run_experiment, test_split
from uniuncer_mini.experiment.runconfig import RunConfig
from uniuncer_mini.models.interface import to_batch
from uniuncer_mini.world.dataset import first_scenes
from uniuncer_mini.world.plotting import draw_plan, draw_scene, draw_uncertainty

if not RUN_DIR:
    RUN_DIR = f"{OUT}/full"
    run_experiment(RunConfig(preset=PRESET, seed=SEED, s_uncer=True, d_uncer=True, uncer_gate=True, out=RUN_DIR),
                   progress=False)
if not BASELINE_DIR:
    BASELINE_DIR = f"{OUT}/baseline"
    run_experiment(RunConfig(preset=PRESET, seed=SEED, out=BASELINE_DIR), progress=False)
cfg, model = load_model(RUN_DIR)
if not (cfg.s_uncer or cfg.d_uncer):
    raise ValueError(f"parameter RUN_DIR: {RUN_DIR} has no Laplace head (s_uncer and d_uncer are off)")
splits = {"stage1": test_split(cfg, progress=False), "hard": hard_split(cfg, progress=False)}
splits = {name: {k: v[:SCENES] for k, v in data.items()} for name, data in splits.items()}
records = {name: analysis.vertex_records(model, data) for name, data in splits.items()}
world = cfg.world_config()
print(f"{RUN_DIR}: s_uncer={cfg.s_uncer}, d_uncer={cfg.d_uncer}, uncer_gate={cfg.uncer_gate} "
      f"({cfg.gate_target}), preset {cfg.preset}; {SCENES} scenes per split")

# %% [markdown]
# ## 1 · Calibration: reliability and PIT
# For each matched vertex and axis, the PIT value u = F(y) is where the true coordinate falls in
# the predicted Laplace(mu, b). A calibrated head gives uniform u: a flat PIT histogram, and a
# reliability curve on the diagonal (the central p-interval holds a share p of the truths). A
# curve below the diagonal means intervals too narrow (overconfident: b too small); above, too wide.
# The summary also gives Spearman's rank correlation of b with the world's true scale: calibration
# on average can hide a b that does not know *which* vertices are noisy.

# %%
summary = []
for split, per_branch in records.items():
    for branch, df in per_branch.items():
        summary.append({"split": split, "branch": branch, "vertices": len(df) // 2,
                        "spearman(b, true scale)": stats.spearmanr(df["b"], df["scale"])[0],
                        "coverage 50 %": analysis.reliability(df["pit"], np.array([0.5]))[0],
                        "coverage 90 %": analysis.reliability(df["pit"], np.array([0.9]))[0],
                        "median b (m)": df["b"].median(), "median true scale (m)": df["scale"].median(),
                        "median |error| (m)": df["error"].median()})
pd.DataFrame(summary).set_index(["split", "branch"]).round(3)

# %%
branches = list(records["stage1"])
fig, axes = plt.subplots(2, len(branches), figsize=(4.2 * len(branches), 7.5), squeeze=False)
for j, branch in enumerate(branches):
    ax = axes[0, j]
    ax.plot([0, 1], [0, 1], color="0.6", ls="--", lw=1, label="calibrated")
    for split, colour in (("stage1", "tab:blue"), ("hard", "tab:red")):
        ax.plot(analysis.LEVELS, analysis.reliability(records[split][branch]["pit"]), marker="o", ms=3,
                color=colour, label=split)
        axes[1, j].hist(records[split][branch]["pit"], bins=20, range=(0, 1), density=True, histtype="step",
                        lw=1.5, color=colour, label=split)
    ax.set(title=f"{branch}: reliability", xlabel="nominal coverage of the central interval",
           ylabel="observed coverage", xlim=(0, 1), ylim=(0, 1))
    ax.legend(fontsize=8)
    axes[1, j].axhline(1.0, color="0.6", ls="--", lw=1)
    axes[1, j].set(title=f"{branch}: PIT histogram (flat = calibrated)", xlabel="PIT value F(y)", ylabel="density")
    axes[1, j].legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# ### One factor on b, fitted on validation scenes
# A b can rank the vertices well and still be too wide or too narrow as a whole. Post-hoc
# recalibration (as temperature scaling for classifiers) multiplies b by one factor per branch,
# fitted on validation scenes; it changes no ranking and nothing the planner read. A run's
# evaluation fits two (its `metrics.json`, all test scenes): on stage1 validation scenes
# (`_recal`), and on validation scenes of both splits, the factor whose worst miss of the 50 and
# 90 % coverage over both splits is least (`_recal_both`). If the split's median b above hardly
# moves while its median error grows, no one factor can be right on both: a head that has only
# seen stage1 scenes does not widen its b on the hard split's.

# %%
run_metrics = json.loads((Path(RUN_DIR) / "metrics.json").read_text())
recalibration = []
for split, prefix in (("stage1", ""), ("hard", "hard_")):
    for branch in branches:
        row = {"split": split, "branch": branch}
        for label, suffix in (("as trained", ""), ("x stage1 factor", "_recal"), ("x both-splits factor", "_recal_both")):
            cov = [run_metrics.get(f"{prefix}{branch}_cov{p}{suffix}") for p in (50, 90)]
            row[f"{label}: cov50 / cov90"] = "(none: run made before)" if None in cov else f"{cov[0]:.3f} / {cov[1]:.3f}"
            if suffix:
                factor = run_metrics.get(f"{branch}{suffix}_factor")
                row[f"{label[2:]}"] = np.nan if factor is None else round(factor, 3)
        recalibration.append(row)
pd.DataFrame(recalibration).set_index(["split", "branch"])

# %% [markdown]
# ## 2 · b against the true scale, cause by cause
# Each dot is a vertex (mean of its two axes; at most 3 000 drawn per cause, the statistics use
# all); the diagonal is b = true scale. A head that reads
# the sensor puts every cause's cloud on the diagonal; a head that has learnt only "how wrong am I
# usually" gives one flat band whatever the world did. The table gives each cause's medians and
# Spearman's correlation within the cause.

# %%
fig, axes = plt.subplots(1, len(branches), figsize=(5.5 * len(branches), 4.8), squeeze=False)
table = []
for ax, branch in zip(axes[0], branches):
    both = pd.concat([records[s][branch].assign(split=s) for s in records])
    per_vertex = both.groupby(["split", "scene", "element", "vertex"]).agg(
        b=("b", "mean"), scale=("scale", "mean"), cause=("cause", "first"), error=("error", "mean")).reset_index()
    per_vertex.loc[per_vertex["split"] == "hard", "cause"] = per_vertex["cause"].where(
        per_vertex["cause"] != "range only", "range only (hard split)")
    for cause, group in sorted(per_vertex.groupby("cause"), key=lambda kv: -len(kv[1])):  # small clouds on top
        shown = group.sample(min(len(group), 3000), random_state=0)
        ax.scatter(shown["scale"], shown["b"], s=4, alpha=0.4, label=f"{cause} ({len(group)})")
        table.append({"branch": branch, "cause": cause, "vertices": len(group), "median b (m)": group["b"].median(),
                      "median true scale (m)": group["scale"].median(), "median |error| (m)": group["error"].median(),
                      "spearman": stats.spearmanr(group["b"], group["scale"])[0] if len(group) > 2 else np.nan})
    lim = [per_vertex[["b", "scale"]].min().min() * 0.8, per_vertex[["b", "scale"]].max().max() * 1.2]
    ax.plot(lim, lim, color="k", lw=1, ls="--", label="b = true scale")
    ax.set(xscale="log", yscale="log", xlim=lim, ylim=lim, title=f"{branch}: predicted b against the world's scale",
           xlabel="true scale (m)", ylabel="predicted b (m)")
    ax.tick_params(which="minor", labelbottom=False, labelleft=False)
    ax.legend(fontsize=7, markerscale=3)
fig.tight_layout()
pd.DataFrame(table).set_index(["branch", "cause"]).round(3)

# %% [markdown]
# ### What b can follow: the head's own error
# A Laplace head trained by NLL learns b as its expected error where it is, so b can follow the
# world's noise only as far as the head's error does. Below, the vertices of each branch in five
# bins of the true scale (fifths, stage1): the head's mean |error| and its mean b per bin. Where
# the error rises with the true scale, b can too. Where the error is flat, b is flat, however
# well calibrated it is. This happens when the head fits a line through many noisy vertices and
# averages their noise away, and what is left is whole elements misplaced. In the reference
# model the map's error is flat and the agents' rises (`results/reference/README.md`, section
# `probe_noise_b/`: the same holds with 2 and 3 times the noise).

# %%
fig, axes = plt.subplots(1, len(branches), figsize=(5.5 * len(branches), 4.2), squeeze=False)
for ax, branch in zip(axes[0], branches):
    df = records["stage1"][branch]
    fifth = pd.qcut(df["scale"], 5)
    binned = df.groupby(fifth, observed=True).agg(scale=("scale", "median"), error=("error", "mean"), b=("b", "mean"))
    ax.plot(binned["scale"], binned["error"], marker="o", label="mean |error| of the head")
    ax.plot(binned["scale"], binned["b"], marker="s", label="mean predicted b")
    ax.plot(binned["scale"], binned["scale"], color="0.6", ls="--", label="the true scale itself")
    ax.set(title=f"{branch}: error and b per fifth of the true scale (stage1)",
           xlabel="median true scale of the fifth (m)", ylabel="metres")
    ax.legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# ## 3 · The gate against scene difficulty
# The uncertainty-aware gate weighs each history step (the temporal features, or the L x T
# ego-status history) by what the uncertainty features say. If it reads them, its weights should
# move with how hard a scene is: how noisy its agents are (mean true scale), whether the hard
# sensor added phantoms or smears, and which event the scene holds. Rows of the heat map are the
# scenes of both splits sorted by the mean true scale of their agents.

# %%
if cfg.uncer_gate:
    scenes = analysis.gate_table(model, splits)
    stacked = np.stack(scenes["weights"])
    per_step = stacked if stacked.ndim == 2 else stacked.mean(-1)       # the ego gate: mean over its L features
    steps = [f"t-{per_step.shape[1] - 1 - i}" if i < per_step.shape[1] - 1 else "t" for i in range(per_step.shape[1])]
    fig, axes = plt.subplots(1, 3 if stacked.ndim == 3 else 2, figsize=(15, 4.5))
    im = axes[0].imshow(per_step, aspect="auto", cmap="viridis", vmin=0, vmax=1, interpolation="nearest")
    axes[0].set(title="gate weight per history step", xlabel="history step", ylabel="scenes (by mean agent true scale)",
                xticks=range(len(steps)), xticklabels=steps)
    fig.colorbar(im, ax=axes[0], label="weight")
    mean_by = pd.DataFrame(per_step, columns=steps).assign(
        group=np.where(scenes["artefacts"].to_numpy() > 0, "with artefacts", "without") + " / " + scenes["event"].to_numpy())
    mean_by.groupby("group").mean().T.plot(ax=axes[1], marker="o")
    axes[1].set(title="mean weight per step, by artefacts / event", xlabel="history step", ylabel="mean gate weight")
    axes[1].legend(fontsize=7)
    if stacked.ndim == 3:
        im = axes[2].imshow(stacked.mean(0).T, aspect="auto", cmap="viridis", interpolation="nearest")
        axes[2].set(title="ego gate: mean L x T weights", xlabel="history step", ylabel="ego-status feature",
                    xticks=range(len(steps)), xticklabels=steps)
        fig.colorbar(im, ax=axes[2], label="weight")
    fig.tight_layout()
    print("Spearman(mean gate weight, mean agent true scale):",
          round(stats.spearmanr(per_step.mean(1), scenes["agent scale"])[0], 3))
else:
    print(f"{RUN_DIR} has no gate (uncer_gate=False): nothing to show here")

# %% [markdown]
# ## 4 · Hard-split scenes with their b
# The hard scenes with the most artefacts: the true scene, the sensor's phantoms and duplicates
# (magenta dotted), and the model's kept predictions with ellipses of ±b per axis around their
# vertices (crimson: agents, teal: map). Smeared agents are circled. Large ellipses where the world was noisy, small
# where it was not, is what a b worth reading looks like.

# %%
hard = splits["hard"]
busy = np.argsort(-((hard["agent_artefact"] > 0).sum(1) + (hard["phantom_kind"] >= 0).sum(1)), kind="stable")[:SHOW]
out = model(to_batch(hard, busy))
fig, axes = plt.subplots(1, len(busy), figsize=(5 * len(busy), 5.2), squeeze=False)
for ax, i, scene in zip(axes[0], range(len(busy)), first_scenes({k: v[busy] for k, v in hard.items()}, len(busy))):
    draw_scene(ax, scene, world)
    keep = out["agent_logits"][i].argmax(-1) < out["agent_logits"].shape[-1] - 1
    if out["agent_b"] is not None:
        k = model.agent_vertex_count
        draw_uncertainty(ax, out["agent_vertices"][i, keep][:, -k:].detach().numpy(),
                         out["agent_b"][i, keep].detach().numpy(), colour="crimson")
    keep = out["map_logits"][i].argmax(-1) < out["map_logits"].shape[-1] - 1
    if out["map_b"] is not None:
        draw_uncertainty(ax, out["map_mu"][i, keep].detach().numpy(), out["map_b"][i, keep].detach().numpy(),
                         colour="teal")
    smeared = (scene["agent_artefact"] == 1) & (scene["agent_class"] >= 0)
    ax.scatter(-scene["agent_box"][smeared, 1], scene["agent_box"][smeared, 0], s=300, facecolors="none",
               edgecolors="magenta", lw=1.5, zorder=8, label="smeared")
    ax.set_title(f"hard scene {int(busy[i])}: {int(smeared.sum())} smeared, "
                 f"{int((scene['phantom_kind'] >= 0).sum())} phantoms / duplicates", fontsize=8)
axes[0, 0].legend(fontsize=7, loc="lower left")
fig.tight_layout()

# %% [markdown]
# ## 5 · Where UniUncer's plan and the baseline's differ most
# Both runs planned every test scene (their `per_scene.npz`); the scenes where the two plans are
# furthest apart (mean distance over the six waypoints) are where the three modules changed the
# decision. For each, which plan is closer to the expert (L2 averaged over the waypoints)?

# %%
def plans(run_dir: str) -> dict:
    with np.load(Path(run_dir) / "per_scene.npz") as z:
        return {name: z[key] for name, key in (("stage1", "plan"), ("hard", "hard_plan")) if key in z.files}


ours, theirs = plans(RUN_DIR), plans(BASELINE_DIR)
rows = []
for split in [s for s in ("stage1", "hard") if s in ours and s in theirs]:
    expert = splits[split]["ego_future"][..., :2]
    a, b = ours[split][:SCENES], theirs[split][:SCENES]
    gap = np.linalg.norm(a - b, axis=-1).mean(1)
    l2_ours, l2_theirs = (np.linalg.norm(p - expert, axis=-1).mean(1) for p in (a, b))
    for i in np.argsort(-gap)[:20]:
        rows.append({"split": split, "scene": int(i), "plans apart (m)": gap[i], "UniUncer L2 (m)": l2_ours[i],
                     "baseline L2 (m)": l2_theirs[i], "closer": "UniUncer" if l2_ours[i] < l2_theirs[i] else "baseline"})
differ = pd.DataFrame(rows)
if differ.empty:
    print("the runs' per_scene.npz hold no plans for the same split")
else:
    print(differ.groupby("split")["closer"].value_counts().unstack(fill_value=0).to_string())
    top = differ.groupby("split").head(2)
    fig, axes = plt.subplots(1, len(top), figsize=(4.6 * len(top), 5), squeeze=False)
    for ax, (_, row) in zip(axes[0], top.iterrows()):
        split, i = row["split"], row["scene"]
        scene = first_scenes({k: v[[i]] for k, v in splits[split].items()}, 1)[0]
        draw_scene(ax, scene, world)
        draw_plan(ax, ours[split][i], colour="tab:green", label=f"UniUncer (L2 {row['UniUncer L2 (m)']:.2f} m)")
        draw_plan(ax, theirs[split][i], colour="tab:cyan", label=f"baseline (L2 {row['baseline L2 (m)']:.2f} m)")
        ax.set_title(f"{split} scene {i}: plans {row['plans apart (m)']:.1f} m apart", fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
differ.round(3).head(10)
