"""Training: batches from a world dataset, planning anchors, the AdamW loop with a one-cycle
schedule, a per-epoch log and the last and best checkpoints (best = lowest validation L2)."""
from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from tqdm.auto import tqdm

from .baselines import EgoMLP, constant_velocity
from .files import atomic_write
from .losses import check_finite, losses
from .metrics import per_scene_planning, planning_metrics
from .observe import COMMANDS

BATCH_KEYS = ("raster", "ego_status", "ego_future", "command", "map_class", "map_points", "map_scale",
              "agent_class", "agent_box", "agent_vertices", "agent_scale")


def to_batch(data: dict, index, device: str = "cpu") -> dict:
    """Torch tensors of the scenes `index`: the raster as float in [0, 1], the rest as stored."""
    batch = {k: torch.as_tensor(np.asarray(data[k][index])) for k in BATCH_KEYS}
    batch["raster"] = batch["raster"].float() / 255.0
    return {k: v.to(device) for k, v in batch.items()}


def planning_anchors(data: dict, k: int, seed: int) -> torch.Tensor:
    """(3, k, 6, 2) anchors: k-means, per command, of how the training experts depart from
    constant-velocity extrapolation (all scenes for a command with fewer than k of them)."""
    rng = np.random.default_rng(seed)
    residual = (data["ego_future"][..., :2] - constant_velocity(data["ego_status"])).reshape(-1, 12)
    out = []
    for c in range(len(COMMANDS)):
        trajs = residual[data["command"] == c].astype(np.float64)
        if len(trajs) < k:
            trajs = residual.astype(np.float64)
        centroids, _ = kmeans2(trajs, k, minit="++", seed=rng)
        out.append(centroids.reshape(k, -1, 2))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def loss_terms(model, out: dict, batch: dict) -> dict:
    return model.loss_terms(out, batch) if isinstance(model, EgoMLP) else losses(model, out, batch)


@torch.no_grad()
def predict_plans(model, data: dict, batch_size: int = 64, device: str = "cpu") -> np.ndarray:
    """(N, 6, 2) plans for the expert's command of every scene."""
    model.eval()
    plans = []
    for start in range(0, len(data["raster"]), batch_size):
        batch = to_batch(data, slice(start, start + batch_size), device)
        plans.append(model.select_plan(model(batch), batch["command"]).cpu().numpy())
    return np.concatenate(plans)


def validation_l2(model, data: dict, device: str) -> float:
    return planning_metrics(per_scene_planning(predict_plans(model, data, device=device), data))["l2_avg"]


def _save(path: Path, model, epoch: int, val_l2: float):
    atomic_write(path, lambda tmp: torch.save({"model": model.state_dict(), "epoch": epoch, "val_l2": val_l2}, tmp))


def train(model, train_data: dict, val_data: dict, schedule: dict, seed: int, run_dir: Path | None = None,
          device: str = "cpu", progress: bool = True) -> dict:
    """Train in place; returns the history (one dict per epoch) and loads the best weights back."""
    n, bs, epochs = len(train_data["raster"]), schedule["batch_size"], schedule["epochs"]
    steps_per_epoch = -(-n // bs)
    optimiser = torch.optim.AdamW(model.parameters(), lr=schedule["lr"], weight_decay=1e-2)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=schedule["lr"],
                                                    total_steps=epochs * steps_per_epoch, pct_start=0.1)
    order = torch.Generator().manual_seed(seed)
    history, best, best_state, step = [], float("inf"), None, 0
    bar = tqdm(total=epochs * steps_per_epoch, desc="train", unit="step", disable=not progress, mininterval=2.0)
    for epoch in range(1, epochs + 1):
        model.train()
        sums, t0 = {}, time.perf_counter()
        for index in torch.randperm(n, generator=order).split(bs):
            batch = to_batch(train_data, index.numpy(), device)
            terms = loss_terms(model, model(batch), batch)
            step += 1
            check_finite(terms, step)
            loss = sum(terms.values())
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            optimiser.step()
            scheduler.step()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v.item()
            sums["loss"] = sums.get("loss", 0.0) + loss.item()
            bar.update()
            bar.set_postfix(loss=f"{loss.item():.3f}", refresh=False)
        val_l2 = validation_l2(model, val_data, device)
        row = {"epoch": epoch, "step": step, "lr": scheduler.get_last_lr()[0],
               **{k: v / steps_per_epoch for k, v in sums.items()}, "val_l2_avg": val_l2,
               "seconds": time.perf_counter() - t0}
        history.append(row)
        improved = val_l2 < best
        if improved:
            best, best_state = val_l2, {k: v.detach().clone() for k, v in model.state_dict().items()}
        if run_dir is not None:
            _append_log(run_dir / "log.csv", row)
            _save(run_dir / "last.pt", model, epoch, val_l2)
            if improved:
                _save(run_dir / "best.pt", model, epoch, val_l2)
    bar.close()
    model.load_state_dict(best_state)
    return {"history": history, "best_val_l2_avg": best, "steps": step}


def _append_log(path: Path, row: dict):
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)
