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
# # 04 · The tables of a sweep
#
# Compiles the tables of a sweep folder (made by `python -m ablations run ...`) laid out like the
# paper's: Tab. 4 (the ablation, with check marks), Tab. 1 (baseline vs the full model, with the
# reference planners), Tab. 5 (parameters and speed) and the uncertainty scores. Each cell is the
# mean ± s.d. over seeds; beside each row, the change vs the baseline with a paired bootstrap 95 %
# interval. Then a bar chart per metric with error bars over seeds, and our rows against the
# paper's: does each module move the metrics the way the paper says?

# %% tags=["parameters"]
SWEEP = "../results/reference/main"  # a sweep folder (relative to this notebook)
COMPARE_WITH = ""  # another sweep folder to compare with cell by cell, empty for none

# %%
from pathlib import Path

for _name, _value in (("SWEEP", SWEEP), ("COMPARE_WITH", COMPARE_WITH)):
    if not isinstance(_value, str) or (_value and not (Path(_value) / "sweep.json").exists()):
        raise ValueError(f"parameter {_name} must be a sweep folder with a sweep.json, got {_value!r}")
if not SWEEP:
    raise ValueError("parameter SWEEP must name a sweep folder")

# %%
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

from uniuncer_mini.evaluation.tables import TableError, compare_with_paper, compile_tables, load_sweep

written = compile_tables(SWEEP)
info, runs = load_sweep(Path(SWEEP))
print(f"{info['grid']['name']}: {len(runs)} finished runs, seeds {info['seeds']}, preset {info['preset']}")

# %% [markdown]
# ## The ablation (Tab. 4 layout) and the main comparison (Tab. 1 layout)
# Each run is scored on two held-out test sets: stage1 scenes (the nuScenes-like split) and the
# hard split of stage2 scenes, where the sensor adds phantoms, duplicates and smears and more
# noise: where the paper expects knowing one's uncertainty to matter most. The `_hard` tables are
# the second block (sweeps made before the hard split existed get it from
# `python -m ablations hard-split SWEEP`).

# %%
for name in ("navhard", "tab4", "tab4_hard", "tab1", "tab1_hard", "tab5", "uncertainty", "uncertainty_hard"):
    if name in written:
        display(Markdown(f"### {name}\n" + written[name]["markdown"]))

# %% [markdown]
# On the two-stage benchmark (grids `navhard_main`, `navhard_ablation`) the first table is the
# paper's Tab. 2 / Tab. 3 layout instead: per row a stage-1 and a stage-2 line of the nine
# sub-metrics and the stage EPDMS, and the final EPDMS with its change vs the baseline (resampling
# groups).
#
# ## Each metric, row by row
# Bars are our rows' means over seeds, error bars one standard deviation, dots the single seeds;
# red diamonds the paper's value of the row it stands for (the paper's scale is nuScenes' or
# Navhard's, not this world's: compare the pattern across rows, not the heights). Dashed lines are the context
# rows: the shortcuts (constant velocity, ego status alone) and the instruments (the planner on
# the sensor's vertices, with the true b, on ground truth), so a bar below the ego-status line
# uses what the model perceives, and the gap to the ground-truth line is what perception leaves.

# %%
import pandas as pd

from uniuncer_mini.evaluation.tables import PAPER_DIR

rows = info["grid"]["rows"]
labels = {r["name"]: r["label"] for r in rows}
present = set(runs["row"])
order = [r["name"] for r in rows if r["name"] in present and not r.get("context")]
context = [r["name"] for r in rows if r["name"] in present and r.get("context")]
paper = pd.read_csv(PAPER_DIR / info["grid"]["paper"]) if info["grid"].get("paper") else None
paper_row = {r["name"]: r.get("paper_row") for r in rows}
two_stage = "epdms" in runs
if two_stage:
    metrics = ["epdms", "epdms_stage1", "epdms_stage2", "stage1_NC", "stage1_DAC", "stage1_EP", "stage2_NC", "stage2_DAC"]
else:
    metrics = ["l2_1s", "l2_2s", "l2_3s", "l2_avg", "col_1s", "col_2s", "col_3s", "col_avg"]


def paper_value(method, metric):
    """The paper's value of a metric for a method (NaN where its table has none)."""
    if paper is None:
        return np.nan
    if not two_stage:
        table = paper.set_index("method")
        return table.loc[method, metric] if method in table.index and metric in table else np.nan
    stage = "Stage 2" if metric.startswith(("stage2", "epdms_stage2")) else "Stage 1"
    column = {"epdms": "epdms", "epdms_stage1": "epdms_stage", "epdms_stage2": "epdms_stage"}.get(
        metric, metric.split("_", 1)[-1].lower())
    match = paper[(paper["method"] == method) & (paper["stage"] == stage)]
    return float(match[column].iloc[0]) if len(match) and column in match else np.nan


styles = ["--", ":", "-.", (0, (5, 1)), (0, (1, 1)), (0, (3, 1, 1, 1))]
fig, axes = plt.subplots(2, 4, figsize=(15, 7), sharex=True)
for ax, metric in zip(axes.ravel(), metrics):
    grouped = runs.groupby("row")[metric]
    means, sds = grouped.mean().reindex(order), grouped.std(ddof=1).reindex(order).fillna(0)
    x = np.arange(len(order))
    ax.bar(x, means, yerr=sds, capsize=3, color="tab:blue", alpha=0.6)
    for i, name in enumerate(order):
        values = runs.loc[runs["row"] == name, metric]
        ax.scatter(np.full(len(values), i), values, color="k", s=8, zorder=3)
        if paper_value(paper_row[name], metric) == paper_value(paper_row[name], metric):   # not NaN
            ax.scatter([i], [paper_value(paper_row[name], metric)], marker="D", color="tab:red", s=22, zorder=4,
                       label="paper" if i == 0 else None)
    for k, name in enumerate(context):
        ax.axhline(grouped.mean()[name], color=f"C{k + 1}", ls=styles[k % len(styles)], lw=1.2, label=labels[name])
    ax.set_title(metric + (" (m)" if metric.startswith("l2") else " (%)"))
    if two_stage:
        ax.set_ylim(0, 100)
    ax.set_xticks(x, [labels[n] for n in order], rotation=35, ha="right", fontsize=7)
handles, names = axes[0, 0].get_legend_handles_labels()
if handles:
    fig.legend(handles, names, loc="lower center", ncol=min(4, len(handles)), fontsize=8, frameon=False)
fig.tight_layout(rect=(0, 0.07 if handles else 0, 1, 1))
plt.show()

# %% [markdown]
# ## The ladder
# Where the grid has the instrument rows (grid `main`): every row's change against ego status
# alone, and the share of the gap from ego status alone to the planner on ground truth it
# recovers. The pairs table sets a row against the row it names (the sensor with its true b
# against the sensor without it).

# %%
for name in ("ladder", "pairs"):
    if name in written:
        display(Markdown(f"### {name}\n" + written[name]["markdown"]))

# %% [markdown]
# ## Knowing b as the noise grows
# Where the grid sets the sensor's noise level row by row (grid `noise_sweep`:
# `world = { noise_mult = ... }`): the instrument planner on the sensor's vertices, with and
# without the world's true b, against the noise multiplier (mean ± s.d. over seeds), the planner on
# ground truth as a line; and below, the change the true b brings (the pairs table's interval).
# Where the two curves part is where knowing one's uncertainty starts to pay.

# %%
noisy = [r for r in rows if "noise_mult" in r["config"].get("world", {}) and r["name"] in present]
if noisy:
    pairs = written["pairs"]["numeric"] if "pairs" in written else pd.DataFrame()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for j, metric in enumerate(("l2_avg", "col_avg")):
        for with_b, colour in ((False, "tab:blue"), (True, "tab:red")):
            chosen = [r for r in noisy if bool(r["config"].get("s_uncer") or r["config"].get("d_uncer")) == with_b]
            mult = [r["config"]["world"]["noise_mult"] for r in chosen]
            values = [runs.loc[runs["row"] == r["name"], metric] for r in chosen]
            axes[0, j].errorbar(mult, [v.mean() for v in values], yerr=[v.std(ddof=1) if len(v) > 1 else 0 for v in values],
                                marker="o", capsize=3, color=colour, label="sensor + true b" if with_b else "sensor")
            if with_b and not pairs.empty:
                rel = pairs.reindex([r["label"] for r in chosen]).drop(columns="versus").astype(float)
                axes[1, j].errorbar(mult, rel[f"d_{metric}"], yerr=[rel[f"d_{metric}"] - rel[f"d_{metric}_lo"],
                                                                     rel[f"d_{metric}_hi"] - rel[f"d_{metric}"]],
                                    marker="o", capsize=3, color=colour)
        if "gt_perception" in present:
            axes[0, j].axhline(runs.loc[runs["row"] == "gt_perception", metric].mean(), color="k", ls="--",
                               lw=1, label="ground truth")
        axes[0, j].set(title=metric + (" (m)" if metric.startswith("l2") else " (%)"), ylabel=metric)
        axes[0, j].legend(fontsize=8)
        axes[1, j].axhline(0, color="0.5", lw=1)
        axes[1, j].set(title=f"true b vs none: change of {metric} (%, 95 % interval)", xlabel="noise multiplier",
                       ylabel="change (%)")
    fig.tight_layout()
    plt.show()
else:
    print("this grid does not vary the sensor's noise (no row sets world.noise_mult)")

# %% [markdown]
# ## Against the paper
# For each row with a paper counterpart: our change vs our baseline (with its interval) beside the
# paper's change vs its baseline. "inside noise" means our interval contains zero: this sweep
# cannot tell the direction.

# %%
try:
    display(compare_with_paper(Path(SWEEP)))
except TableError as err:
    print(f"no comparison with the paper: {err}")

# %% [markdown]
# ## Against another sweep
# A comparison of two sweeps cell by cell says what it can attribute: where the presets, test
# scenes, seeds or threads differ (a fresh `make run` against the reference, say), a row's
# difference between the sweeps mixes those with the row's own effect; only the Δ columns inside
# each sweep compare rows on the same scenes.

# %%
if COMPARE_WITH:
    from uniuncer_mini.evaluation.tables import compare_sweeps, setup_differences
    display(Markdown("\n".join(setup_differences(Path(SWEEP), Path(COMPARE_WITH)))))
    display(compare_sweeps(Path(SWEEP), Path(COMPARE_WITH)))
else:
    print("COMPARE_WITH is empty: no second sweep to compare with")
