"""The two-stage pseudo-closed-loop evaluation of a planner (REFERENCE.md section 5, a Navhard
analogue) on the groups of `navhard`, and its table:

    python -m uniuncer_mini.evaluation.two_stage --groups 20      # the reference plans (expert, constant velocity, standing still)

Trained planners (the ego-status MLP, the instrument rows, mini SparseDrive and DiffusionDrive)
are scored here by runs with RunConfig.benchmark = "navhard": grids navhard_main, navhard_ablation.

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
score (each scene's EPDMS under the filter's variant), plan (N, 8, 2). A group's stage-1 frames are
observed as navhard.samples observes them (the same random stream), its candidates after them.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import pickle
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from ..files import atomic_write
from ..geometry import to_frame
from ..models.baselines import constant_velocity
from ..models.interface import predict_plans
from ..world.config import WorldConfig
from ..world.dataset import cache_dir, stack
from ..world.observe import observe
from ..world.scenario import RawScene
from .epdms import FILTER_VARIANTS, SUB_METRICS, aggregate, epdms, human_filter
from .navhard import (FUTURE, NAVHARD_STREAM, PLAN_TIMES, build_groups, centre_poses, drive, frame_at, plan_poses, route, score_plan,
                      track_plan)
from .scorer import ego_progress

CANDIDATE_SPEEDS = (0.8, 1.0, 1.2)       # the expert's pace, scaled
CANDIDATE_OFFSETS = (-1.0, 0.0, 1.0)     # m to the left of the expert's path, reached linearly by 4 s
PREPARED_FORMAT = "navhard_prepared_1"   # bump when the candidates or references change
PREPARE_CHUNK = 10                       # groups a preparing process takes at once
Planner = Callable[[dict], np.ndarray]   # observed frames (stacked like a world dataset) -> plans (N, 8, 2)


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


def _prepare_chunk(chunk: list[RawScene]) -> list[dict[int, PreparedHalf]]:
    return [{half: PreparedHalf(reference(g, g.current - half), candidates(g, half)) for half in (0, 1)} for g in chunk]


def prepare(groups: list[RawScene], progress: bool = True, workers: int | None = None) -> list[dict[int, PreparedHalf]]:
    """Per group, half -> its reference and candidates: the planner-independent part of the
    evaluation, made once for all the planners scored on these groups (in parallel processes,
    default one per core up to 2)."""
    workers = workers or min(os.cpu_count() or 1, 2 if len(groups) >= 8 else 1)
    chunks = [groups[a:a + PREPARE_CHUNK] for a in range(0, len(groups), PREPARE_CHUNK)]
    bar = tqdm(total=len(groups), desc="stage-2 candidates", unit="group", disable=not progress)
    out = []
    with contextlib.ExitStack() as resources:
        pool = resources.enter_context(ProcessPoolExecutor(workers)) if workers > 1 else None
        for part in (pool.map(_prepare_chunk, chunks) if pool else map(_prepare_chunk, chunks)):
            out += part
            bar.update(len(part))
    bar.close()
    return out


def benchmark_groups(cfg: WorldConfig, n: int, seed: int, progress: bool = True):
    """(groups, prepared) of groups 0..n-1 of world seed `seed`: what every planner scored on them
    shares, the preparation cached beside the world datasets (it costs about a second a group)."""
    groups = build_groups(cfg, seed, range(n))
    path = cache_dir() / f"navhard_prepared_{n}_s{seed}_{cfg.cache_key(seed, PREPARED_FORMAT, n)}.pkl"
    if path.exists():
        try:
            return groups, pickle.loads(path.read_bytes())
        except Exception as err:   # truncated or from other code: prepare again
            print(f"warning: {path} is unreadable ({type(err).__name__}); preparing again", file=sys.stderr)
    prepared = prepare(groups, progress)
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(pickle.dumps(prepared)))
    return groups, prepared


def _score(plan, run: RawScene, now: int, ref: Reference, previous=None):
    """(sub-metrics, tracked states) of a plan at record `now` of a run."""
    return score_plan(np.asarray(plan, float), run, now, ref.best_progress, previous)


def evaluate(planner: Planner, groups: list[RawScene], cfg: WorldConfig, seed: int = 0, progress: bool = True,
             prepared: list | None = None, filter_variant: str = "recomputed") -> tuple[dict, dict]:
    """(metrics in %, per-scene arrays) of a planner over the groups (epdms.aggregate); prepared:
    `prepare(groups)`, made here when not given; filter_variant: the human filter's ("recomputed"
    or "columns"). The planner plans every frame of a group at once (one batch)."""
    if filter_variant not in FILTER_VARIANTS:
        raise ValueError(f"filter_variant must be one of {FILTER_VARIANTS}, got {filter_variant!r}")
    prepared = prepare(groups, progress) if prepared is None else prepared
    rows, subs, experts, planned = [], [], [], []   # (stage, group, half, distance), the planner's and the expert's
                                                    # sub-metrics, the plans
    for g, group in enumerate(tqdm(groups, desc="two-stage", unit="group", disable=not progress)):
        halves = (1, 0)   # the companion first: its plan is the one 0.5 s before the frame at t
        observed = []
        for half in halves:   # the stage-1 frame first: it is navhard.samples' observation of it
            rng = np.random.default_rng([seed, NAVHARD_STREAM, g, half])
            observed.append(observe(frame_at(group, group.current - half), cfg, rng, False))
            observed += [observe(frame_at(c.run, c.now), cfg, rng, True) for c in prepared[g][half].candidates]
        plans = iter(np.asarray(planner(stack(observed)), float))
        previous = None
        for half in halves:
            ready = prepared[g][half]
            plan = next(plans)
            sub, previous = _score(plan, group, group.current - half, ready.reference, previous)
            rows.append((1, g, half, np.nan))
            subs.append(sub)
            experts.append(ready.reference.expert)
            planned.append(plan)
            for c in ready.candidates:
                rows.append((2, g, half, float(np.linalg.norm(plan[-1] - c.start))))
                planned.append(next(plans))
                subs.append(_score(planned[-1], c.run, c.now, c.reference)[0])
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
                 **{f"sub_{m}": v for m, v in sub.items()}, "plan": np.array(planned, np.float32)}
    return aggregate(per_scene), per_scene


def model_planner(model) -> Planner:
    """A planner of models.interface (trained, 8-pose plans) as the benchmark calls it."""
    return lambda data: predict_plans(model, data)


def reference_planners() -> dict[str, Planner]:
    """Planners that need no training: the expert's own future (an upper bound: it reads the
    future), constant velocity (the ego's current velocity extrapolated), standing still."""
    return {"expert": lambda data: data["ego_future"][..., :2],
            "constant velocity": lambda data: constant_velocity(data["ego_status"], FUTURE),
            "standing still": lambda data: np.zeros((len(data["ego_status"]), FUTURE, 2))}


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
    parser.add_argument("--planners", nargs="+", help="score only these planners (names as in the table)")
    args = parser.parse_args(argv)
    if args.groups < 1:
        parser.error(f"--groups must be >= 1, got {args.groups}")
    known = list(reference_planners())
    unknown = [p for p in args.planners or () if p not in known]
    if unknown:
        parser.error(f"--planners: unknown {unknown[0]!r} (known: {', '.join(known)})")
    cfg = WorldConfig()
    groups, prepared = benchmark_groups(cfg, args.groups, args.seed)
    wanted = set(args.planners or known)
    planners = {name: p for name, p in reference_planners().items() if name in wanted}
    results = {name: evaluate(planner, groups, cfg, args.seed, prepared=prepared, filter_variant=args.filter)[0]
               for name, planner in planners.items()}
    print(table(results, args.filter))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
