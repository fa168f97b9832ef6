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
# # 03 · Train and evaluate one experiment
#
# This is the parameterized notebook the ablation sweep executes once per (grid row, seed). It
# calls `uniuncer_mini.experiment.run.run_experiment`, the same function as
# `python -m uniuncer_mini.experiment.run`, so a notebook run and a headless run give the same numbers.
#
# 1. parameters: the paper's three flags, the options where the official code differs, seed,
#    preset and the run folder; validated before anything is generated or written;
# 2. the run: world datasets (cached) -> training -> evaluation on held-out test scenes;
# 3. training curves; 4. a few test scenes with the plan against the expert; 5. the metrics.

# %%
_BEFORE_PARAMETERS = set(globals())

# %% tags=["parameters"]
S_UNCER = False                # static Laplace head + uncertainty fusion of map queries
D_UNCER = False                # dynamic Laplace head + uncertainty fusion of agent queries
UNCER_GATE = False             # uncertainty-aware gate on history
GATE_TARGET = "temporal"       # "temporal" (T weights on temporal features) or "ego" (L x T on ego status)
OPTIONS = {}                   # other RunConfig fields, e.g. {"scale_activation": "clamp", "epochs": 4}
SEED = 0                       # model initialisation and batch order
PRESET = "quick"               # "smoke", "quick" or "paper"
OUT = "../results/notebooks/03_run"  # run folder (relative to this notebook)
PROGRESS = True                # progress bars (a sweep turns them off)
SHOW_SCENES = 4                # test scenes drawn with their plans

# %%
from uniuncer_mini.experiment.runconfig import RunConfig

_PARAMETERS = {"S_UNCER", "D_UNCER", "UNCER_GATE", "GATE_TARGET", "OPTIONS", "SEED", "PRESET", "OUT", "PROGRESS",
               "SHOW_SCENES"}
_unknown = sorted(k for k in set(globals()) - _BEFORE_PARAMETERS - _PARAMETERS if not k.startswith("_") and k != "RunConfig")
if _unknown:
    raise ValueError(f"unknown parameter {_unknown[0]!r}; this notebook takes {sorted(_PARAMETERS)}")
for _name, _value, _kind in (("PROGRESS", PROGRESS, bool), ("SHOW_SCENES", SHOW_SCENES, int), ("OPTIONS", OPTIONS, dict)):
    if not isinstance(_value, _kind) or (_kind is int and (isinstance(_value, bool) or _value < 0)):
        raise ValueError(f"parameter {_name} must be a {'non-negative ' if _kind is int else ''}{_kind.__name__}, "
                         f"got {_value!r}")
_clash = sorted(set(OPTIONS) & {"s_uncer", "d_uncer", "uncer_gate", "gate_target", "seed", "preset", "out"})
if _clash:
    raise ValueError(f"OPTIONS must not set {_clash[0]!r}: it has its own parameter")
cfg = RunConfig.from_dict({"s_uncer": S_UNCER, "d_uncer": D_UNCER, "uncer_gate": UNCER_GATE, "gate_target": GATE_TARGET,
                           "seed": SEED, "preset": PRESET, "out": OUT, **OPTIONS})
cfg

# %% [markdown]
# ## The run
# Datasets come from the cache when an earlier run made them; every row and seed of a preset sees
# the same train, validation and test scenes. The best checkpoint (lowest validation L2) is the one
# evaluated.

# %%
import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from IPython.display import Markdown

from uniuncer_mini.evaluation import navhard, two_stage
from uniuncer_mini.experiment.run import datasets, run_experiment
from uniuncer_mini.world.dataset import first_scenes
from uniuncer_mini.world.plotting import draw_plan, draw_scene

metrics = run_experiment(cfg, progress=PROGRESS)
run_dir = Path(cfg.out)
print(f"{metrics['run_id']}: {metrics['total_s']:.0f} s, metrics in {run_dir / 'metrics.json'}")

# %% [markdown]
# ## Training curves
# Each loss term with its weight applied (see `uniuncer_mini.models.losses`), and the validation L2 that
# selects the best checkpoint. Stage 1 trains the whole model on all its losses; after the dotted
# line, stage 2 trains the planner alone on the frozen perception, over more scenes (planning
# terms only).

# %%
if (run_dir / "log.csv").exists():
    log = pd.read_csv(run_dir / "log.csv")
    terms = [c for c in log.columns if c not in ("epoch", "stage", "step", "lr", "loss", "val_l2_avg", "seconds")]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.5))
    log.plot(x="epoch", y=terms + ["loss"], ax=ax0, logy=True, title="training loss terms (weighted)")
    ax0.legend(fontsize=7, ncol=3)
    log.plot(x="epoch", y="val_l2_avg", ax=ax1, marker="o", title="validation L2 avg (m, ST-P3)", legend=False)
    if (log["stage"] == 2).any():
        for ax in (ax0, ax1):
            ax.axvline(log.loc[log["stage"] == 2, "epoch"].min() - 0.5, color="k", ls=":", lw=1)
    fig.tight_layout()
    plt.show()
else:
    print("the constant-velocity planner has nothing to train")

# %% [markdown]
# ## Plans on test scenes
# The expert's future in orange, the plan (the best-scoring mode of the expert's command) in cyan.
# On the two-stage benchmark: the stage-1 frames (t) of the first groups, with their 4 s plans.

# %%
if SHOW_SCENES:
    with np.load(run_dir / "per_scene.npz") as stored_scenes:
        plans = stored_scenes["plan"]
        if cfg.benchmark == "navhard":
            plans = plans[(stored_scenes["stage"] == 1) & (stored_scenes["half"] == 0)]
    test = (navhard.samples(cfg.world_config(), cfg.data_seed + 2, range(SHOW_SCENES), (0,))
            if cfg.benchmark == "navhard" else datasets(cfg, progress=False)["test"])
    world = cfg.world_config()
    fig, axes = plt.subplots(1, SHOW_SCENES, figsize=(3.3 * SHOW_SCENES, 3.6), squeeze=False)
    for ax, scene, plan in zip(axes[0], first_scenes(test, SHOW_SCENES), plans):
        draw_scene(ax, scene, world)
        draw_plan(ax, plan)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ## Metrics
# Open loop in the paper's ST-P3 convention (the value at t is the mean over the steps up to t)
# and per step; collision rates in percent. Perception: precision and recall of detections within
# 1 m of mean vertex error. Uncertainty (Laplace heads only): NLL, CRPS (m), coverage of the central
# 50 % / 90 % intervals, miscalibration area, and the Spearman correlation of the predicted scale
# with the world's true noise scale. On the two-stage benchmark: the EPDMS table of the paper's Tab. 2.

# %%
stored = json.loads((run_dir / "metrics.json").read_text())
if cfg.benchmark == "navhard":   # the two-stage benchmark: EPDMS and its nine sub-metrics per stage, in %
    display(Markdown(two_stage.table({metrics["run_id"]: stored}, stored["human_filter"])))
else:
    planning = pd.DataFrame({conv: {f"{m} {h}": stored[f"{m}_{h}{suffix}"] for m in ("l2", "col")
                                    for h in ("1s", "2s", "3s", "avg")}
                             for conv, suffix in (("ST-P3", ""), ("per step", "_step"))})
    display(planning.style.format("{:.3f}"))
    branches = {br: {k[len(br) + 1:]: v for k, v in stored.items() if k.startswith(br + "_")} for br in ("map", "agent")}
    display(pd.DataFrame(branches).style.format("{:.3f}", na_rep="-"))
print({k: stored.get(k) for k in ("params_m", "fps", "train_s", "test_scenes")})
