"""EPDMS and its two-stage aggregation (REFERENCE.md section 5), from per-scene sub-metric scores.

    EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16

The human filter (stage 1 only): every sub-metric the expert's own trajectory fails (scores 0)
counts as passed (1) for the planner. Devkits before a 2025-09 fix filtered only the sub-metric
columns and left the score unfiltered ("columns"); later ones recompute the score from the
filtered sub-metrics ("recomputed", the default here); a table says which.

Two stages: a group is a stage-1 scene (half 0) and its companion 0.5 s earlier (half 1), each
with stage-2 candidates prepared in advance. A candidate weighs exp(-d^2 / (2 * 0.1)), d the
distance (m) from the planner's planned stage-1 endpoint to the candidate's start, normalised
within its half, uniform where every weight vanishes. Group score = 0.5 * (S1 * S2w + S1' * S2w');
the final EPDMS is the mean over groups (not the stage-1 mean times the stage-2 mean).
"""
from __future__ import annotations

import numpy as np

SUB_METRICS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
MULTIPLIERS = ("NC", "DAC", "DDC", "TLC")
WEIGHTS = {"EP": 5, "TTC": 5, "LK": 2, "HC": 2, "EC": 2}
KERNEL_VARIANCE = 0.1   # m^2, of the stage-2 weight (devkits before v2.1.2: exp(-d))
VANISHED = 1e-8         # a half whose weights sum below this (every candidate ~2 m or more away) weighs uniformly
FILTER_VARIANTS = ("recomputed", "columns")


def epdms(sub: dict) -> np.ndarray:
    """Per-scene EPDMS in [0, 1] from the nine sub-metric arrays (name -> (N,))."""
    product = np.prod([np.asarray(sub[m], float) for m in MULTIPLIERS], axis=0)
    weighted = sum(w * np.asarray(sub[m], float) for m, w in WEIGHTS.items()) / sum(WEIGHTS.values())
    return product * weighted


def human_filter(agent: dict, expert: dict, variant: str = "recomputed") -> tuple[dict, np.ndarray]:
    """(filtered sub-metrics, per-scene score) of stage-1 scenes: a sub-metric the expert scores 0
    on is 1 for the agent; the score recomputed from the filtered sub-metrics, or ("columns") the
    unfiltered score beside filtered columns."""
    if variant not in FILTER_VARIANTS:
        raise ValueError(f"variant must be one of {FILTER_VARIANTS}, got {variant!r}")
    filtered = {m: np.where(np.asarray(expert[m]) == 0, 1.0, np.asarray(agent[m], float)) for m in SUB_METRICS}
    return filtered, epdms(filtered if variant == "recomputed" else agent)


def stage2_weights(distance: np.ndarray) -> np.ndarray:
    """Normalised weights of one half's stage-2 candidates at these distances (m)."""
    with np.errstate(under="ignore"):   # a candidate metres away weighs 0
        w = np.exp(-np.square(np.asarray(distance, float)) / (2 * KERNEL_VARIANCE))
    return np.full(len(w), 1 / len(w)) if w.sum() < VANISHED else w / w.sum()


def _halves(per_scene: dict):
    """Per group and half, in order: (group, stage-1 score, kernel-weighted stage-2 sub-metrics and score)."""
    stage, group, half = (np.asarray(per_scene[k]) for k in ("stage", "group", "half"))
    sub = {m: np.asarray(per_scene[f"sub_{m}"], float) for m in SUB_METRICS}
    score = np.asarray(per_scene["score"], float) if "score" in per_scene else epdms(sub)
    first = stage == 1
    for g in np.unique(group[first]):
        for h in (0, 1):
            s1 = score[first & (group == g) & (half == h)]
            candidates = (stage == 2) & (group == g) & (half == h)
            if len(s1) != 1 or not candidates.any():
                raise ValueError(f"group {g} half {h}: needs one stage-1 scene and at least one stage-2 candidate, "
                                 f"got {len(s1)} and {int(candidates.sum())}")
            w = stage2_weights(np.asarray(per_scene["distance"])[candidates])
            yield g, s1[0], {m: w @ sub[m][candidates] for m in SUB_METRICS} | {"score": w @ score[candidates]}


def group_scores(per_scene: dict) -> np.ndarray:
    """(G,) each group's score 0.5 * (S1 * S2w + S1' * S2w'), in [0, 1], in the order of the group
    ids: their mean is the final EPDMS (so resampling groups resamples it)."""
    scores = {}
    for g, s1, weighted in _halves(per_scene):
        scores[g] = scores.get(g, 0.0) + 0.5 * s1 * weighted["score"]
    return np.array([scores[g] for g in sorted(scores)])


def aggregate(per_scene: dict) -> dict:
    """Metrics (in %) of a two-stage run from its per-scene arrays (the contract of per_scene.npz):
    sub_<metric> (filtered), stage (1, 2), group, half (0, 1), distance (NaN for stage 1), and
    optionally score (each scene's EPDMS: human_filter's "columns" variant; default: from sub).
    epdms: mean over groups of the group score; epdms_stage1: mean stage-1 score;
    epdms_stage2 and stage2_<metric>: kernel-weighted within each half, averaged over halves;
    stage1_<metric>: means over the stage-1 scenes."""
    stage = np.asarray(per_scene["stage"])
    sub = {m: np.asarray(per_scene[f"sub_{m}"], float) for m in SUB_METRICS}
    score = np.asarray(per_scene["score"], float) if "score" in per_scene else epdms(sub)
    first = stage == 1
    out = {"epdms_stage1": score[first].mean(), **{f"stage1_{m}": sub[m][first].mean() for m in SUB_METRICS}}
    halves = [weighted for _, _, weighted in _halves(per_scene)]
    out["epdms_stage2"] = np.mean([w["score"] for w in halves])
    out.update({f"stage2_{m}": np.mean([w[m] for w in halves]) for m in SUB_METRICS})
    out["epdms"] = group_scores(per_scene).mean()
    return {k: 100 * float(v) for k, v in out.items()}
