"""One experiment: RunConfig -> world datasets -> train -> evaluate -> metrics.json.

    python -m uniuncer_mini.experiment.run --preset quick --seed 0 --s-uncer --d-uncer --uncer-gate --out results/runs/full

The run folder gets config.json (first), log.csv (per epoch), last.pt and best.pt, resume.pt
while training is unfinished (a run of the same config started again takes it up), per_scene.npz
(per test scene and step: L2, collisions, the plan; the same with the prefix hard_ for the hard
split) and, last and only for a run that finished, metrics.json (hard_... for the hard split).
A run with benchmark="navhard" learns 4 s plans and is scored on the two-stage benchmark instead
(evaluation.two_stage: per_scene.npz and metrics.json in issue 10's contract, EPDMS in %).
The notebook 03_train_and_evaluate calls the same run_experiment.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ..allocator import keep_freed_memory
from ..evaluation import two_stage
from ..evaluation.evaluate import efficiency, evaluate, recalibration_factors
from ..evaluation.metrics import HARD_PREFIX
from ..evaluation.navhard import training_frames
from ..files import atomic_write, write_json
from ..models.baselines import ConstantVelocity, EgoMLP
from ..models.losses import NonFiniteLoss
from ..models.model import InstrumentPlanner, MiniSparseDrive
from ..world.config import DATASET_FORMAT, ConfigError
from ..world.dataset import dataset
from .runconfig import CHOICES, RunConfig
from .train import RESUME, planning_anchors, resume_state, train, trajectory_anchors

RESULTS = ("metrics.json", "per_scene.npz")
STALE = RESULTS + ("log.csv", "last.pt", "best.pt")


def run_id(cfg: RunConfig) -> str:
    flags = [name for name in ("s_uncer", "d_uncer", "uncer_gate") if getattr(cfg, name)]
    source = [] if cfg.perception == "learned" else [cfg.perception]
    return f"{'+'.join(source + flags) or cfg.planner}__seed{cfg.seed}"


def datasets(cfg: RunConfig, progress: bool = True) -> dict:
    """Train, validation and test scenes of the run's preset, and a hard test split as large as
    the test split, of stage2 scenes (the hard sensor's artefacts), and validation scenes of the
    hard split (for b's recalibration): independent random streams of the world (data_seed, +1, +2,
    +3, +5), shared by every row and seed that uses the same world and preset. With hard_train_share, that share of the first stage's scenes is stage2 scenes of stream data_seed + 4;
    hard_train_extra adds that many more of the same stream on top.
    On the two-stage benchmark: frames with 4 s futures to train on, and the groups to score on."""
    world = cfg.world_config()
    if cfg.benchmark == "navhard":
        out = {"planner": training_frames(world, max(cfg.resolved("train_scenes"), cfg.resolved("planner_scenes")),
                                          cfg.data_seed, progress),
               "val": training_frames(world, cfg.resolved("val_scenes"), cfg.data_seed + 1, progress),
               "groups": two_stage.benchmark_groups(world, cfg.resolved("test_scenes"), cfg.data_seed + 2, progress)}
        out["train"] = {k: v[:cfg.resolved("train_scenes")] for k, v in out["planner"].items()}
        return out
    train_scenes = max(cfg.resolved("train_scenes"), cfg.resolved("planner_scenes"))
    out = {"train": dataset(world, train_scenes, cfg.data_seed, "stage1", progress=progress),
           "val": val_split(cfg, progress), "val_hard": hard_val_split(cfg, progress),
           "test": test_split(cfg, progress), "hard": hard_split(cfg, progress)}
    # the first k scenes of a stream are the k scenes of a smaller dataset: the planner stage's
    # scenes include the perception stage's stage1 scenes
    out["planner"] = out["train"]
    n_share = round(cfg.hard_train_share * cfg.resolved("train_scenes"))
    n_easy, n_hard = cfg.resolved("train_scenes") - n_share, n_share + cfg.hard_train_extra
    out["train"] = {k: v[:n_easy] for k, v in out["planner"].items()}
    if n_hard:  # the first stage also learns what the hard sensor does (its b, its artefacts)
        hard = dataset(world, n_hard, cfg.data_seed + 4, "stage2", progress=progress)
        out["train"] = {k: np.concatenate([v, hard[k]]) for k, v in out["train"].items()}
    return out


def val_split(cfg: RunConfig, progress: bool = True) -> dict:
    return dataset(cfg.world_config(), cfg.resolved("val_scenes"), cfg.data_seed + 1, "stage1", progress=progress)


def hard_val_split(cfg: RunConfig, progress: bool = True) -> dict:
    """Validation scenes of the hard split (stage2, stream data_seed + 5): b's recalibration on both splits."""
    return dataset(cfg.world_config(), cfg.resolved("val_scenes"), cfg.data_seed + 5, "stage2", progress=progress)


def test_split(cfg: RunConfig, progress: bool = True) -> dict:
    return dataset(cfg.world_config(), cfg.resolved("test_scenes"), cfg.data_seed + 2, "stage1", progress=progress)


def hard_split(cfg: RunConfig, progress: bool = True) -> dict:
    return dataset(cfg.world_config(), cfg.resolved("test_scenes"), cfg.data_seed + 3, "stage2", progress=progress)


def build_model(cfg: RunConfig, train_data: dict | None = None, anchors: torch.Tensor | None = None):
    """The run's planner (models.interface), untrained; the model's planners need their
    planning anchors: from train_data, or given (a checkpoint's shape)."""
    if cfg.planner == "constant_velocity":
        return ConstantVelocity(cfg.horizon)
    if cfg.planner == "ego_mlp":
        return EgoMLP(horizon=cfg.horizon)
    if anchors is None and cfg.planner == "diffusiondrive":
        anchors = trajectory_anchors(train_data, cfg.anchors, cfg.seed)
    elif anchors is None:
        anchors = planning_anchors(train_data, cfg.anchors, cfg.seed)
    perception_model = MiniSparseDrive if cfg.perception == "learned" else InstrumentPlanner
    return perception_model(cfg.model_config(), anchors)


def load_model(run_dir, checkpoint: str | None = None):
    """(RunConfig, trained planner in eval mode) of a finished run folder, from the checkpoint file
    given, else from the one the run was scored with (its RunConfig.checkpoint)."""
    run_dir = Path(run_dir)
    cfg = RunConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    if cfg.planner == "constant_velocity":  # nothing was trained, so nothing was saved
        return cfg, build_model(cfg).eval()
    state = torch.load(run_dir / (checkpoint or f"{cfg.checkpoint}.pt"), map_location="cpu")["model"]
    anchors = torch.zeros_like(state["planner.anchors"]) if "planner.anchors" in state else None
    model = build_model(cfg, anchors=anchors)
    model.load_state_dict(state)
    return cfg, model.eval()


def run_experiment(cfg: RunConfig, progress: bool = True) -> dict:
    """Run one experiment and return its metrics; with cfg.out, also write the run folder."""
    if not isinstance(cfg, RunConfig):
        raise ConfigError(f"run_experiment needs a RunConfig, got {type(cfg).__name__}")
    run_dir = Path(cfg.out) if cfg.out else None
    tag, resumed = (resume_tag(cfg) if run_dir else None), None
    if run_dir is not None:
        if run_dir.exists() and not run_dir.is_dir():
            raise ConfigError(f"RunConfig.out: {run_dir} exists and is not a folder")
        run_dir.mkdir(parents=True, exist_ok=True)
        resumed = resume_state(run_dir, tag)
        # a rerun replaces the previous results, a failed one leaves none; one that takes up an
        # interrupted training keeps its log and checkpoints (train rewrites them from resume.pt)
        for name in RESULTS if resumed is not None else STALE + (RESUME,):
            (run_dir / name).unlink(missing_ok=True)
        write_json(run_dir / "config.json", cfg.to_dict())
    torch.set_num_threads(cfg.threads or int(os.environ.get("OMP_NUM_THREADS") or os.cpu_count() or 1))
    keep_freed_memory()  # up to a tenth of a training step was page faults (allocator.py)
    t_start = time.perf_counter()
    data = datasets(cfg, progress)
    t_data = time.perf_counter()
    torch.manual_seed(cfg.seed)
    model, summary = build_model(cfg, data["train"]).to(cfg.device), {}
    if any(p.requires_grad for p in model.parameters()):
        summary = train(model, data["train"], data["val"], cfg.schedule, cfg.seed, run_dir=run_dir, device=cfg.device,
                        progress=progress, planner_data=data["planner"], fusion_delay=cfg.fusion_delay,
                        checkpoint=cfg.checkpoint, resume_tag=tag, resumed=resumed, b_lr_scale=cfg.b_lr_scale,
                        shift_pixels=cfg.shift_augment)
    t_train = time.perf_counter()
    metrics, per_scene = score(model, data, cfg, progress)
    t_end = time.perf_counter()
    metrics.update({
        "run_id": run_id(cfg), "schedule": cfg.schedule, "dataset_format": DATASET_FORMAT, "train_scenes": len(data["train"]["raster"]),
        "planner_scenes": len(data["planner"]["raster"]) if cfg.schedule["planner_epochs"] else 0,
        "train_steps": summary.get("steps", 0), "best_val_l2_avg": summary.get("best_val_l2_avg"),
        "data_s": t_data - t_start, "train_s": t_train - t_data, "eval_s": t_end - t_train, "total_s": t_end - t_start,
        "threads": torch.get_num_threads(),
    })
    if run_dir is not None:
        atomic_write(run_dir / "per_scene.npz", lambda tmp: np.savez_compressed(tmp, **per_scene), suffix=".tmp.npz")
        write_json(run_dir / "metrics.json", metrics)
        (run_dir / RESUME).unlink(missing_ok=True)
    return metrics


def resume_tag(cfg: RunConfig) -> dict:
    """What an interrupted run's resume.pt must match to be taken up: the same config in the same
    dataset format. Only the fields set away from their defaults count, so a field added to
    RunConfig later (with a default that keeps what came before) does not orphan a resume.pt."""
    defaults = RunConfig().to_dict()
    return {k: v for k, v in cfg.to_dict().items() if v != defaults[k]} | {"dataset_format": DATASET_FORMAT}


def score(model, data: dict, cfg: RunConfig, progress: bool = True) -> tuple[dict, dict]:
    """(metrics, per-scene arrays) of a trained planner on the run's benchmark: open loop on the
    test and the hard split, or the two-stage EPDMS on the groups (and its speed on the validation
    frames); test_scenes: the scenes (groups) scored."""
    if cfg.benchmark == "navhard":
        groups, prepared = data["groups"]
        metrics, per_scene = two_stage.evaluate(two_stage.model_planner(model), groups, cfg.world_config(),
                                                cfg.data_seed + 2, progress, prepared)
        return metrics | efficiency(model, data["val"]) | {"test_scenes": len(groups), "human_filter": "recomputed"}, per_scene
    factors = recalibration_factors(model, data["val"], data["val_hard"])  # b's recalibration, fitted on validation
    metrics, per_scene = evaluate(model, data["test"], factors=factors)
    hard_metrics, hard_per_scene = evaluate_hard(model, data["hard"], factors)
    return metrics | hard_metrics | {"test_scenes": len(data["test"]["raster"])}, per_scene | hard_per_scene


def evaluate_hard(model, hard: dict, factors: dict | None = None) -> tuple[dict, dict]:
    """(metrics, per-scene arrays) on the hard split, named with HARD_PREFIX; factors: evaluate's."""
    metrics, per_scene = evaluate(model, hard, speed=False, factors=factors)
    metrics["test_scenes"] = len(hard["raster"])
    return ({HARD_PREFIX + k: v for k, v in metrics.items()}, {HARD_PREFIX + k: v for k, v in per_scene.items()})


def score_hard_split(run_dir) -> dict:
    """Score a finished run folder made before runs were scored on the hard split: its hard_
    arrays join per_scene.npz, then its hard_ metrics metrics.json; returns those metrics."""
    run_dir = Path(run_dir)
    cfg = RunConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    metrics = json.loads((run_dir / "metrics.json").read_text())
    model = load_model(run_dir)[1]
    factors = recalibration_factors(model, val_split(cfg, progress=False), hard_val_split(cfg, progress=False))
    hard_metrics, hard_per_scene = evaluate_hard(model, hard_split(cfg, progress=False), factors)
    with np.load(run_dir / "per_scene.npz") as z:
        arrays = {k: z[k] for k in z.files} | hard_per_scene
    atomic_write(run_dir / "per_scene.npz", lambda tmp: np.savez_compressed(tmp, **arrays), suffix=".tmp.npz")
    write_json(run_dir / "metrics.json", metrics | hard_metrics)
    return hard_metrics


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m uniuncer_mini.experiment.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=CHOICES["preset"], help="data size and schedule (default quick)")
    p.add_argument("--benchmark", choices=CHOICES["benchmark"], help="open_loop (default) or navhard (two-stage EPDMS)")
    p.add_argument("--seed", type=int, help="model initialisation and batch order (default 0)")
    p.add_argument("--out", type=Path, help="run folder (config.json, metrics.json, log.csv, checkpoints)")
    p.add_argument("--config", type=Path, help="JSON file of RunConfig fields; flags given here override it")
    for flag, help_ in (("--s-uncer", "static Laplace head + fusion"), ("--d-uncer", "dynamic Laplace head + fusion"),
                        ("--uncer-gate", "uncertainty-aware gate"), ("--map-refine", "map vertices refined from the raster"),
                        ("--token-scale", "instrument probe: true log b in each token's MLP, no fusion module"),
                        ("--fresh-noise", "instrument sensor rows: each training batch draws the sensor's noise anew")):
        p.add_argument(flag, action="store_true", default=None, help=help_)
    for name in ("gate_target", "scale_activation", "scale_evidence", "dynamic_vertices", "fusion_input", "fusion_mode", "fusion_residual", "uncertainty_source",
                 "planner", "perception", "planner_reads", "diffusion_status", "device", "checkpoint", "mode_score"):
        p.add_argument("--" + name.replace("_", "-"), choices=CHOICES[name])
    p.add_argument("--gate-bias", type=float)
    p.add_argument("--b-jitter", type=float, help="instrument rows with b: s.d. of the training-time jitter of log b")
    p.add_argument("--b-lr-scale", type=float, help="learning rate of the ways in for b, as a multiple of --lr")
    p.add_argument("--hard-train-share", type=float, help="share of the first stage's training scenes drawn from stage2")
    p.add_argument("--hard-train-extra", type=int, help="stage2 scenes added to the first stage's training scenes")
    for name in ("data_seed", "threads", "modes", "planner_ensemble", "fusion_delay", "train_scenes", "planner_scenes", "val_scenes", "test_scenes",
                 "epochs", "planner_epochs", "batch_size"):
        p.add_argument("--" + name.replace("_", "-"), type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    values = {}
    if args.config:
        try:
            values = json.loads(args.config.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            parser.error(f"--config {args.config}: {err}")
        if not isinstance(values, dict):
            parser.error(f"--config {args.config}: expected a JSON object of RunConfig fields")
    cli = {k: v for k, v in vars(args).items() if v is not None and k not in ("config", "quiet")}
    if "out" in cli:
        cli["out"] = str(cli["out"])
    values.update(cli)
    try:
        cfg = RunConfig.from_dict(values)
    except (ConfigError, TypeError) as err:
        parser.error(str(err))
    if cfg.out and Path(cfg.out).exists() and not Path(cfg.out).is_dir():
        parser.error(f"--out {cfg.out}: exists and is not a folder")
    try:
        metrics = run_experiment(cfg, progress=not args.quiet)
    except NonFiniteLoss as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in metrics.items() if k.startswith(("l2_", "col_", "epdms")) and "step" not in k},
                     indent=None))
    if cfg.out:
        print(f"wrote {cfg.out}/metrics.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
