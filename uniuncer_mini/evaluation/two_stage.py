"""The two-stage pseudo-closed-loop evaluation of a planner (REFERENCE.md section 5, a Navhard
analogue) on the groups of `navhard`, and its table:

    python -m uniuncer_mini.evaluation.two_stage --groups 20      # the reference plans (expert, constant velocity, standing still)
    python -m uniuncer_mini.evaluation.two_stage --groups 20 --train-groups 2000   # and trained planners (TRAINED)

Stage 1: each half of a group (the frame at t and its companion 0.5 s earlier) as the stage-1
sensor renders it; the planner's 8-pose plan is tracked and scored with its agents reacting; the
human filter (a sub-metric the expert's own plan fails counts as passed) applies here only, in
either devkit variant: "recomputed" (the default: the score from the filtered sub-metrics) or
"columns" (filtered columns beside the unfiltered score). EP is against the expert's progress; EC compares the plan
at t with the companion's plan (0.5 s earlier), and is 1 where there is no earlier plan.
Stage 2: candidates prepared in advance, independent of the planner: for each half, the world runs
on for 4 s under CANDIDATE_SPEEDS x CANDIDATE_OFFSETS variations of the expert's plan (tracked,
agents reacting), and a candidate is the frame that run reaches 4 s later, rendered by the hard
(stage2) sensor. The planner plans again there; each candidate's score weighs by the distance from
the planner's planned stage-1 endpoint to the candidate's start (epdms.aggregate).
per_scene arrays follow issue 10's contract: sub_NC ... sub_EC, stage, group, half, distance, and
score (each scene's EPDMS under the filter's variant).
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from ..experiment.train import planning_anchors, train
from ..geometry import to_frame
from ..models.baselines import EgoMLP, constant_velocity
from ..models.interface import BATCH_KEYS, to_batch
from ..models.model import InstrumentPlanner, ModelConfig
from ..world.config import WorldConfig
from ..world.dataset import stack
from ..world.observe import observe
from ..world.scenario import RawScene
from .epdms import FILTER_VARIANTS, SUB_METRICS, aggregate, epdms, human_filter
from .navhard import (FUTURE, PLAN_TIMES, build_groups, centre_poses, drive, frame_at, plan_poses, route, samples,
                      score_plan, track_plan)
from .scorer import ego_progress

CANDIDATE_SPEEDS = (0.8, 1.0, 1.2)       # the expert's pace, scaled
CANDIDATE_OFFSETS = (-1.0, 0.0, 1.0)     # m to the left of the expert's path, reached linearly by 4 s
Planner = Callable[[dict], np.ndarray]   # an observed sample (world arrays of one scene) -> plan (8, 2)


@dataclass
class Reference:
    """What a scene's score needs that no planner changes: the expert's own sub-metrics there (the
    human filter) and its progress (the EP reference)."""
    expert: dict
    best_progress: float


@dataclass
class Candidate:
    run: RawScene          # the world run the candidate plan drove
    now: int               # the run's record where the candidate starts (4 s after its stage-1 frame)
    start: np.ndarray      # (2,) the ego's centre there, in the stage-1 frame's ego frame (m)
    reference: Reference   # of the candidate's scene


@dataclass
class PreparedHalf:
    """A group's half, prepared in advance for every planner: its reference and its candidates."""
    reference: Reference
    candidates: list[Candidate]


def expert_plan(run: RawScene, now: int) -> np.ndarray:
    """(8, 2) the run's ego over the FUTURE records after `now`, in the ego frame there."""
    return to_frame(run.ego[now + 1:now + 1 + FUTURE, :2], run.ego[now, :2], run.ego[now, 2])


def varied_plans(plan: np.ndarray) -> list[np.ndarray]:
    """The expert's plan (8, 2) at each pace of CANDIDATE_SPEEDS (past its end: on at its last
    velocity) and each lateral offset of CANDIDATE_OFFSETS (across its heading)."""
    poses = plan_poses(plan)
    velocity = (poses[-1, :2] - poses[-2, :2]) / (PLAN_TIMES[-1] - PLAN_TIMES[-2])
    out = []
    for speed in CANDIDATE_SPEEDS:
        t = speed * PLAN_TIMES[1:]
        xy = np.stack([np.interp(t, PLAN_TIMES, poses[:, k]) for k in (0, 1)], 1)
        xy += np.maximum(t - PLAN_TIMES[-1], 0)[:, None] * velocity
        heading = np.interp(t, PLAN_TIMES, np.unwrap(poses[:, 2]))
        normal = np.stack([-np.sin(heading), np.cos(heading)], 1)
        out += [xy + offset * (PLAN_TIMES[1:] / PLAN_TIMES[-1])[:, None] * normal for offset in CANDIDATE_OFFSETS]
    return out


def reference(run: RawScene, now: int) -> Reference:
    """The expert's sub-metrics and progress at record `now` of a run."""
    sub, states = score_plan(expert_plan(run, now), run, now)
    return Reference(sub, ego_progress(states, route(frame_at(run, now))))


def candidates(group: RawScene, half: int) -> list[Candidate]:
    """The stage-2 candidates of a group's half."""
    now = group.current - half
    speed = float(group.ego[now, 3])
    out = []
    for plan in varied_plans(expert_plan(group, now)):
        states = track_plan(plan, speed)
        run = drive(group, now, states, records=now + 2 * FUTURE + 1)
        out.append(Candidate(run, now + FUTURE, centre_poses(states[-1:])[0, :2], reference(run, now + FUTURE)))
    return out


def prepare(groups: list[RawScene], progress: bool = True) -> list[dict[int, PreparedHalf]]:
    """Per group, half -> its reference and candidates: the planner-independent part of the
    evaluation, made once for all the planners scored on these groups."""
    return [{half: PreparedHalf(reference(g, g.current - half), candidates(g, half)) for half in (0, 1)}
            for g in tqdm(groups, desc="stage-2 candidates", unit="group", disable=not progress)]


def _plan_and_score(planner: Planner, run: RawScene, now: int, ref: Reference, cfg: WorldConfig, rng, stage2: bool,
                    previous=None):
    """(the planner's sub-metrics, its plan, its tracked states) at record `now` of a run."""
    plan = np.asarray(planner(observe(frame_at(run, now), cfg, rng, stage2)), float)
    sub, states = score_plan(plan, run, now, ref.best_progress, previous)
    return sub, states, plan


def evaluate(planner: Planner, groups: list[RawScene], cfg: WorldConfig, seed: int = 0, progress: bool = True,
             prepared: list | None = None, filter_variant: str = "recomputed") -> tuple[dict, dict]:
    """(metrics in %, per-scene arrays) of a planner over the groups (epdms.aggregate); prepared:
    `prepare(groups)`, made here when not given; filter_variant: the human filter's ("recomputed"
    or "columns")."""
    if filter_variant not in FILTER_VARIANTS:
        raise ValueError(f"filter_variant must be one of {FILTER_VARIANTS}, got {filter_variant!r}")
    prepared = prepare(groups, progress) if prepared is None else prepared
    rows, subs, experts = [], [], []   # (stage, group, half, distance), the planner's and the expert's sub-metrics
    for g, group in enumerate(tqdm(groups, desc="two-stage", unit="group", disable=not progress)):
        previous = None
        for half in (1, 0):   # the companion first: its plan is the one 0.5 s before the frame at t
            rng = np.random.default_rng([seed, g, half])
            ready = prepared[g][half]
            sub, previous, plan = _plan_and_score(planner, group, group.current - half, ready.reference, cfg, rng,
                                                  False, previous)
            rows.append((1, g, half, np.nan))
            subs.append(sub)
            experts.append(ready.reference.expert)
            for c in ready.candidates:
                rows.append((2, g, half, float(np.linalg.norm(plan[-1] - c.start))))
                subs.append(_plan_and_score(planner, c.run, c.now, c.reference, cfg, rng, True)[0])
                experts.append(None)
    stage, group_index, half_index, distance = (np.array(column) for column in zip(*rows))
    sub = {m: np.array([s[m] for s in subs], float) for m in SUB_METRICS}
    score = epdms(sub)
    first = stage == 1   # the human filter, on stage 1 only
    filtered, score[first] = human_filter({m: v[first] for m, v in sub.items()},
                                          {m: np.array([e[m] for e in experts if e is not None]) for m in SUB_METRICS},
                                          filter_variant)
    for m in SUB_METRICS:
        sub[m][first] = filtered[m]
    per_scene = {"stage": stage, "group": group_index, "half": half_index, "distance": distance, "score": score,
                 **{f"sub_{m}": v for m, v in sub.items()}}
    return aggregate(per_scene), per_scene


def reference_planners() -> dict[str, Planner]:
    """Planners that need no training: the expert's own future (an upper bound: it reads the
    future), constant velocity (the ego's current velocity extrapolated), standing still."""
    return {"expert": lambda sample: sample["ego_future"][:, :2],
            "constant velocity": lambda sample: constant_velocity(sample["ego_status"][None], FUTURE)[0],
            "standing still": lambda sample: np.zeros((FUTURE, 2))}


TRAINED = ("ego-status MLP", "planner on ground truth", "planner on the sensor's vertices")


def trained_planner(kind: str, cfg: WorldConfig, seed: int, groups: int, epochs: int | None = None,
                    progress: bool = True) -> Planner:
    """A planner of TRAINED with 4 s plans, trained on both frames of `groups` groups of world seed
    `seed` (keep it apart from the evaluation's), a tenth of them held out to choose the best
    epoch: the ego-status MLP (baselines.EgoMLP, default 30 epochs), or the model's planner on the
    ground truth or on the sensor's vertices (model.InstrumentPlanner, the open-loop ladder's
    instrument rows, default 12 epochs)."""
    if kind not in TRAINED:
        raise ValueError(f"kind must be one of {TRAINED}, got {kind!r}")
    data = samples(cfg, seed, range(groups))
    n_val = max(2, len(data["raster"]) // 10)
    torch.manual_seed(seed)
    if kind == TRAINED[0]:
        model, schedule = EgoMLP(horizon=FUTURE), dict(epochs=30, planner_epochs=0, batch_size=64, lr=2e-3)
    else:
        perception = "ground_truth" if kind == TRAINED[1] else "sensor"
        model = InstrumentPlanner(ModelConfig(perception=perception), planning_anchors(data, 6, seed))
        schedule = dict(epochs=12, planner_epochs=0, batch_size=32, lr=2e-3)
    schedule["epochs"] = schedule["epochs"] if epochs is None else epochs
    train(model, {k: v[n_val:] for k, v in data.items()}, {k: v[:n_val] for k, v in data.items()}, schedule, seed,
          progress=progress)
    model.eval()

    def plan(sample):
        batch = to_batch(stack([{k: sample[k] for k in BATCH_KEYS}]), slice(0, 1))  # the dataset's dtypes
        with torch.no_grad():
            return model.select_plan(model(batch), batch["command"])[0].numpy()
    return plan


def table(results: dict[str, dict], filter_variant: str = "recomputed") -> str:
    """Markdown in the layout of the paper's Tab. 2: per planner a stage-1 and a stage-2 line of
    the nine sub-metrics and the stage EPDMS, and the final EPDMS; its caption names the human
    filter's variant."""
    lines = [f"Human filter on stage 1: {filter_variant} variant.", "",
             "| planner | stage | " + " | ".join(SUB_METRICS) + " | EPDMS (stage) | EPDMS |",
             "|:--|--|" + "--|" * (len(SUB_METRICS) + 2)]
    for name, m in results.items():
        for stage in (1, 2):
            cells = " | ".join(f"{m[f'stage{stage}_{s}']:.1f}" for s in SUB_METRICS)
            final = f"{m['epdms']:.1f}" if stage == 1 else ""
            label = name if stage == 1 else ""
            lines.append(f"| {label} | {stage} | {cells} | {m[f'epdms_stage{stage}']:.1f} | {final} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uniuncer_mini.evaluation.two_stage", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--groups", type=int, default=20,
                        help="groups of a stage-1 frame and its companion (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="world seed of the groups (default 0)")
    parser.add_argument("--filter", choices=FILTER_VARIANTS, default="recomputed",
                        help="the human filter's devkit variant (default recomputed)")
    parser.add_argument("--train-groups", type=int, default=0,
                        help="also train and score the planners of TRAINED on this many groups of world seed SEED + 1")
    parser.add_argument("--train-epochs", type=int,
                        help="epochs of every trained planner (default: 30 the MLP, 12 the others)")
    parser.add_argument("--planners", nargs="+", help="score only these planners (names as in the table)")
    args = parser.parse_args(argv)
    if args.groups < 1:
        parser.error(f"--groups must be >= 1, got {args.groups}")
    if args.train_groups < 0 or args.train_groups == 1:
        parser.error(f"--train-groups must be 0 (none) or >= 2, got {args.train_groups}")
    if args.train_epochs is not None and args.train_epochs < 1:
        parser.error(f"--train-epochs must be >= 1, got {args.train_epochs}")
    known = list(reference_planners()) + list(TRAINED)
    unknown = [p for p in args.planners or () if p not in known]
    if unknown:
        parser.error(f"--planners: unknown {unknown[0]!r} (known: {', '.join(known)})")
    cfg = WorldConfig()
    groups = build_groups(cfg, args.seed, range(args.groups))
    prepared = prepare(groups)
    wanted = set(args.planners or known)
    planners = {name: p for name, p in reference_planners().items() if name in wanted}
    for kind in TRAINED if args.train_groups else ():
        if kind in wanted:
            planners[kind] = trained_planner(kind, cfg, args.seed + 1, args.train_groups, args.train_epochs)
    results = {name: evaluate(planner, groups, cfg, args.seed, prepared=prepared, filter_variant=args.filter)[0]
               for name, planner in planners.items()}
    print(table(results, args.filter))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
