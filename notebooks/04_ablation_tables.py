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

from uniuncer_mini.tables import TableError, compare_with_paper, compile_tables, load_sweep

written = compile_tables(SWEEP)
info, runs = load_sweep(Path(SWEEP))
print(f"{info['grid']['name']}: {len(runs)} finished runs, seeds {info['seeds']}, preset {info['preset']}")

# %% [markdown]
# ## The ablation (Tab. 4 layout) and the main comparison (Tab. 1 layout)

# %%
for name in ("tab4", "tab1", "tab5", "uncertainty"):
    if name in written:
        display(Markdown(f"### {name}\n" + written[name]["markdown"]))

# %% [markdown]
# ## Each metric, row by row
# Bars are our rows' means over seeds, error bars one standard deviation, dots the single seeds;
# red diamonds the paper's value of the row it stands for (the paper's scale is nuScenes', not
# this world's: compare the pattern across rows, not the heights). Dashed lines are the context
# rows: the shortcuts (constant velocity, ego status alone) and the instruments (the planner on
# the sensor's vertices, with the true b, on ground truth), so a bar below the ego-status line
# uses what the model perceives, and the gap to the ground-truth line is what perception leaves.

# %%
import pandas as pd

from uniuncer_mini.tables import PAPER_DIR

rows = info["grid"]["rows"]
labels = {r["name"]: r["label"] for r in rows}
present = set(runs["row"])
order = [r["name"] for r in rows if r["name"] in present and not r.get("context")]
context = [r["name"] for r in rows if r["name"] in present and r.get("context")]
paper = pd.read_csv(PAPER_DIR / info["grid"]["paper"]).set_index("method") if info["grid"].get("paper") else None
paper_row = {r["name"]: r.get("paper_row") for r in rows}
metrics = ["l2_1s", "l2_2s", "l2_3s", "l2_avg", "col_1s", "col_2s", "col_3s", "col_avg"]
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
        if paper is not None and paper_row[name] in paper.index and metric in paper:
            ax.scatter([i], [paper.loc[paper_row[name], metric]], marker="D", color="tab:red", s=22, zorder=4,
                       label="paper" if i == 0 else None)
    for k, name in enumerate(context):
        ax.axhline(grouped.mean()[name], color=f"C{k + 1}", ls=styles[k % len(styles)], lw=1.2, label=labels[name])
    ax.set_title(metric + (" (m)" if metric.startswith("l2") else " (%)"))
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
    from uniuncer_mini.tables import compare_sweeps, setup_differences
    display(Markdown("\n".join(setup_differences(Path(SWEEP), Path(COMPARE_WITH)))))
    display(compare_sweeps(Path(SWEEP), Path(COMPARE_WITH)))
else:
    print("COMPARE_WITH is empty: no second sweep to compare with")
