# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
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
SWEEP = "../results/reference/nuscenes_ablation"  # a sweep folder (relative to this notebook)

# %%
from pathlib import Path

if not isinstance(SWEEP, str) or not (Path(SWEEP) / "sweep.json").exists():
    raise ValueError(f"parameter SWEEP must be a sweep folder with a sweep.json, got {SWEEP!r}")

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
# Bars are means over seeds, error bars one standard deviation; dots are the single seeds.

# %%
labels = {r["name"]: r["label"] for r in info["grid"]["rows"]}
order = [r["name"] for r in info["grid"]["rows"] if r["name"] in set(runs["row"])]
metrics = ["l2_1s", "l2_2s", "l2_3s", "l2_avg", "col_1s", "col_2s", "col_3s", "col_avg"]
fig, axes = plt.subplots(2, 4, figsize=(15, 6.5), sharex=True)
for ax, metric in zip(axes.ravel(), metrics):
    grouped = runs.groupby("row")[metric]
    means, sds = grouped.mean().reindex(order), grouped.std(ddof=1).reindex(order).fillna(0)
    x = np.arange(len(order))
    ax.bar(x, means, yerr=sds, capsize=3, color="tab:blue", alpha=0.6)
    for i, name in enumerate(order):
        values = runs.loc[runs["row"] == name, metric]
        ax.scatter(np.full(len(values), i), values, color="k", s=8, zorder=3)
    ax.set_title(metric + (" (m)" if metric.startswith("l2") else " (%)"))
    ax.set_xticks(x, [labels[n] for n in order], rotation=35, ha="right", fontsize=7)
fig.tight_layout()
plt.show()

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
