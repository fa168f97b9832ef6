"""Training: batches from a world dataset, planning anchors, the AdamW loop with a one-cycle
schedule, a per-epoch log and the last and best checkpoints (best = lowest validation L2), and
resume.pt: after every epoch, all a training interrupted there needs to go on as if it had not
been (weights, optimiser, schedule, batch order, random state, log)."""
from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from tqdm.auto import tqdm

from ..evaluation.metrics import per_scene_planning, planning_metrics
from ..files import atomic_write
from ..models.baselines import constant_velocity
from ..models.fusion import UncertaintyFusion
from ..models.planner import ScaleInput
from ..models.interface import predict_plans, to_batch
from ..models.losses import check_finite
from ..world.observe import COMMANDS
from .augment import draw_shifts, shift_scenes

RESUME = "resume.pt"


def expert_departures(data: dict) -> np.ndarray:
    """(N, 2 T) how each training expert departs from constant-velocity extrapolation of its ego status."""
    horizon = data["ego_future"].shape[1]
    residual = data["ego_future"][..., :2] - constant_velocity(data["ego_status"], horizon)
    return residual.reshape(len(residual), -1).astype(np.float64)


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k centroids of points; fewer points than k would leave clusters empty (NaN-seeded anchors)."""
    if len(points) < k:
        raise ValueError(f"{k} planning anchors need at least {k} training scenes, got {len(points)}")
    return kmeans2(points, k, minit="++", seed=rng)[0]


def planning_anchors(data: dict, k: int, seed: int) -> torch.Tensor:
    """(3, k, T, 2) anchors (T: the experts' waypoints): k-means, per command, of the experts'
    departures (all scenes for a command with fewer than k of them)."""
    rng = np.random.default_rng(seed)
    departures = expert_departures(data)
    out = []
    for c in range(len(COMMANDS)):
        trajs = departures[data["command"] == c]
        if len(trajs) < k:
            trajs = departures
        out.append(_kmeans(trajs, k, rng).reshape(k, -1, 2))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def trajectory_anchors(data: dict, k: int, seed: int) -> torch.Tensor:
    """(3, k, T, 2) anchors of a planner that denoises whole trajectories (diffusion.DiffusionPlanner):
    k-means of all the experts' departures, the same k for every command (DiffusionDrive has one
    anchor set; the command reaches it through the ego status)."""
    centroids = _kmeans(expert_departures(data), k, np.random.default_rng(seed))
    anchors = torch.tensor(centroids.reshape(k, -1, 2), dtype=torch.float32)
    return anchors.expand(len(COMMANDS), -1, -1, -1).clone()


def validation_l2(model, data: dict, device: str) -> float:
    return planning_metrics(per_scene_planning(predict_plans(model, data, device=device), data))["l2_avg"]


def _save(path: Path, model, epoch: int, val_l2: float):
    atomic_write(path, lambda tmp: torch.save({"model": model.state_dict(), "epoch": epoch, "val_l2": val_l2}, tmp))


def resume_state(run_dir: Path | None, tag, mmap: bool = False) -> dict | None:
    """The state run_dir/resume.pt holds if it was written by a training tagged `tag` (None: no
    resuming), else None. mmap: map the tensors instead of reading them (cheap, to check the tag
    only; never train on such a state)."""
    path = None if run_dir is None or tag is None else Path(run_dir) / RESUME
    if path is None or not path.exists():
        return None
    state = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    return state if state.get("tag") == tag else None


@torch.no_grad()
def planner_input_cache(model, data: dict, batch_size: int = 64, device: str = "cpu") -> dict:
    """The planner's inputs (model.planner_inputs: perception dict, ego status, temporal features)
    of every scene, from the frozen model, stacked along the scenes."""
    model.eval()
    parts = []
    for start in range(0, len(data["raster"]), batch_size):
        parts.append(model.planner_inputs(to_batch(data, slice(start, start + batch_size), device, model.batch_keys)))

    def stack(items):
        if isinstance(items[0], dict):
            return {k: stack([it[k] for it in items]) for k in items[0]}
        return None if items[0] is None else torch.cat(items)
    return stack(parts)


def _index(inputs, index):
    if isinstance(inputs, dict):
        return {k: _index(v, index) for k, v in inputs.items()}
    return None if inputs is None else inputs[index]


def train(model, train_data: dict, val_data: dict, schedule: dict, seed: int, run_dir: Path | None = None,
          device: str = "cpu", progress: bool = True, planner_data: dict | None = None, fusion_delay: int = 0,
          checkpoint: str = "best", resume_tag=None, resumed: dict | None = None, b_lr_scale: float = 1.0,
          shift_pixels: int = 0) -> dict:
    """Train in place, in two stages: `epochs` of the whole model on all its losses over
    train_data, then `planner_epochs` of the planner alone on the planner's inputs of the frozen
    rest over planner_data (default train_data; SparseDrive's schedule: perception first, then
    planning on what it perceives; a frozen perception costs one forward pass per scene, so the
    planner can see more scenes). With fusion_delay > 0 the ways in for b (fusion modules,
    token_scale's ScaleInput) stay frozen through the first stage and the first fusion_delay
    planner epochs (a fusion with residual "zero_init" and ScaleInput start as the identity), so b
    is added to a planner that has learned without it. b_lr_scale multiplies the learning rate of
    those ways in for b (1: the same as the rest). With shift_pixels > 0 every first-stage batch is
    translated scene by scene by up to that many pixels (of the model's resolution) in x and y
    (augment.shift_scenes; the planner stage reads the scenes as they are). Returns the history (one dict per epoch);
    with checkpoint "best" it loads the best weights (lowest validation L2, over both stages) back,
    with "last" it keeps those of the last epoch. With run_dir and resume_tag (any value that
    equals itself only for the same experiment), every epoch ends by writing run_dir/resume.pt;
    resumed (what resume_state read from there, for the same tag) is taken up after its epoch: the
    outcome is the same, bit for bit, as that of a training never interrupted."""
    planner_data = train_data if planner_data is None else planner_data
    bs = schedule["batch_size"]
    epochs, planner_epochs = schedule["epochs"], schedule.get("planner_epochs", 0)
    order = torch.Generator().manual_seed(seed)
    log = {"history": [], "best": float("inf"), "best_state": None, "step": 0}
    total = epochs * -(-len(train_data["raster"]) // bs) + planner_epochs * -(-len(planner_data["raster"]) // bs)
    bar = tqdm(total=total, desc="train", unit="step", disable=not progress, mininterval=2.0)
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        log.update(resumed["log"])
        order.set_state(resumed["order"])
        torch.set_rng_state(resumed["rng"])
        (run_dir / "log.csv").unlink(missing_ok=True)
        for row in log["history"]:
            _append_log(run_dir / "log.csv", row)
        bar.update(log["step"])
        print(f"resuming the training after epoch {len(log['history'])} of {epochs + planner_epochs}", flush=True)

    b_pathway = [p for m in model.modules() if isinstance(m, (UncertaintyFusion, ScaleInput)) for p in m.parameters()]

    def run_stage(stage: int, n_epochs: int, n: int, parameters, step_loss):
        if not n_epochs:
            return
        if resumed is None or resumed["stage"] < stage:
            done = 0
        else:  # the epochs of this stage the resumed training had finished (all of an earlier stage)
            done = resumed["epoch"] if resumed["stage"] == stage else n_epochs
        if done == n_epochs:
            return
        steps_per_epoch = -(-n // bs)
        groups, max_lr = _parameter_groups(parameters, b_pathway, schedule["lr"], b_lr_scale)
        optimiser = adamw(groups, schedule["lr"])
        scheduler = torch.optim.lr_scheduler.OneCycleLR(optimiser, max_lr=max_lr,
                                                        total_steps=n_epochs * steps_per_epoch, pct_start=0.1)
        if done:
            optimiser.load_state_dict(resumed["optimiser"])
            scheduler.load_state_dict(resumed["scheduler"])
        for epoch in range(done, n_epochs):
            for p in b_pathway:  # frozen parameters get no gradient, so AdamW leaves them as they are
                p.requires_grad_(fusion_delay == 0 or (stage == 2 and epoch >= fusion_delay))
            model.train()
            sums, t0 = {}, time.perf_counter()
            for index in torch.randperm(n, generator=order).split(bs):
                terms = step_loss(index.numpy())
                log["step"] += 1
                check_finite(terms, log["step"])
                loss = sum(terms.values())
                optimiser.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(parameters, 5.0)
                optimiser.step()
                scheduler.step()
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v.item()
                sums["loss"] = sums.get("loss", 0.0) + loss.item()
                bar.update()
                bar.set_postfix(loss=f"{loss.item():.3f}", refresh=False)
            _end_epoch(model, log, stage, scheduler, sums, steps_per_epoch, val_data, device, run_dir, t0)
            if run_dir is not None and resume_tag is not None:  # last: the random state after validation
                state = {"tag": resume_tag, "stage": stage, "epoch": epoch + 1, "model": model.state_dict(),
                         "optimiser": optimiser.state_dict(), "scheduler": scheduler.state_dict(),
                         "order": order.get_state(), "rng": torch.get_rng_state(),
                         "log": {k: log[k] for k in ("history", "best", "best_state", "step")}}
                atomic_write(run_dir / RESUME, lambda tmp: torch.save(state, tmp))

    def joint_loss(index):
        batch = to_batch(train_data, index, device, model.batch_keys)
        if shift_pixels:
            batch = shift_scenes(batch, draw_shifts(seed, log["step"], len(index), shift_pixels),
                                 model.cfg.resolution)
        return model.loss_terms(model(batch), batch)
    run_stage(1, epochs, len(train_data["raster"]), list(model.parameters()), joint_loss)

    if planner_epochs:
        cache = planner_input_cache(model, planner_data, device=device)

        def planner_loss(index):
            batch = {k: torch.as_tensor(np.asarray(planner_data[k][index])).to(device) for k in model.planning_keys}
            inputs = model.training_inputs(_index(cache, torch.as_tensor(index)), batch)
            return model.planning_loss(model.planner(**inputs), batch)
        run_stage(2, planner_epochs, len(planner_data["raster"]), list(model.planner.parameters()), planner_loss)
    bar.close()
    if checkpoint == "best":
        model.load_state_dict(log["best_state"])
    return {"history": log["history"], "best_val_l2_avg": log["best"], "steps": log["step"]}


def adamw(parameters, lr: float) -> torch.optim.AdamW:
    """The optimiser of every training stage. foreach: each update a few ops over all parameters
    instead of about ten per tensor (torch's default on a CPU), the same values to the bit, a step
    of AdamW 13-15 -> 9-10 ms for the quick preset's model (results/reference/probes/fused_adamw.py).
    fused (3 ms) rounds differently, and a run resumed with it mid-stage went on differently from
    one never stopped (tests/test_run.py's interrupted run), so not fused."""
    return torch.optim.AdamW(parameters, lr=lr, weight_decay=1e-2, foreach=True)


def _parameter_groups(parameters: list, b_pathway: list, lr: float, b_lr_scale: float):
    """AdamW's parameter groups and their peak learning rates: one group, or, with b_lr_scale != 1,
    the ways in for b in a second group at b_lr_scale x lr. AdamW moves every parameter by about
    its learning rate a step whatever its gradient's size, so a module whose gradients are mostly
    noise moves the tokens the planner reads as far as one whose gradients carry a signal."""
    b_ids = {id(p) for p in b_pathway}
    rest, ways_in = [p for p in parameters if id(p) not in b_ids], [p for p in parameters if id(p) in b_ids]
    if b_lr_scale == 1 or not ways_in:
        return parameters, lr
    return [{"params": rest}, {"params": ways_in}], [lr, lr * b_lr_scale]


def _end_epoch(model, log, stage, scheduler, sums, steps_per_epoch, val_data, device, run_dir, t0):
    val_l2 = validation_l2(model, val_data, device)
    epoch = len(log["history"]) + 1
    row = {"epoch": epoch, "stage": stage, "step": log["step"], "lr": scheduler.get_last_lr()[0],
           **{k: v / steps_per_epoch for k, v in sums.items()}, "val_l2_avg": val_l2,
           "seconds": time.perf_counter() - t0}
    log["history"].append(row)
    improved = val_l2 < log["best"]
    if improved:
        log["best"], log["best_state"] = val_l2, {k: v.detach().clone() for k, v in model.state_dict().items()}
    if run_dir is not None:
        _append_log(run_dir / "log.csv", row)
        _save(run_dir / "last.pt", model, epoch, val_l2)
        if improved:
            _save(run_dir / "best.pt", model, epoch, val_l2)


def _append_log(path: Path, row: dict):
    """Append a row; a row with other columns (the planner stage logs fewer loss terms) rewrites
    the file with the union of the columns."""
    rows = []
    if path.exists():
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    fields = list(dict.fromkeys([k for r in rows for k in r] + list(row)))
    if rows and list(rows[0]) == fields:
        with open(path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=fields).writerow(row)
        return
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows + [row])
