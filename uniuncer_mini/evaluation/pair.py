"""One row against another, of the same sweep or of two sweeps made on the same test scenes (the
same dataset format, data seed and number of scenes; two worlds that differ only in the sensor
share the scenes' truth, so they pair too): the tables' paired bootstrap over test scenes, the
seeds both rows finished pooled, on the test and the hard split (`python -m ablations pair`).
A grid's `versus` does this for rows of one grid; this is for a probe against the sweep it probes."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .tables import HARD_PREFIX, TableError, format_change, load_sweep, paired_bootstrap, per_scene_averages

SAME_SCENES = ("dataset_format", "test_scenes", "hard_test_scenes")  # what two runs must share to be paired


def _finished_seeds(sweep: Path, row: str) -> dict[int, Path]:
    info, runs = load_sweep(sweep)
    names = [r["name"] for r in info["grid"]["rows"]]
    if row not in names:
        raise TableError(f"{sweep}: no row {row!r} (rows: {', '.join(names)})")
    return {int(s): sweep / "runs" / f"{row}__seed{s}" for s in runs.seed[runs.row == row]}


def _scenes(folder: Path) -> tuple:
    metrics = json.loads((folder / "metrics.json").read_text())
    config = json.loads((folder / "config.json").read_text()) if (folder / "config.json").exists() else {}
    return tuple(metrics.get(k) for k in SAME_SCENES) + (config.get("data_seed", 0),)


def pair_rows(sweep_a: Path, row_a: str, row_b: str, sweep_b: Path | None = None) -> pd.DataFrame:
    """Per split (test, hard): the change (%) of l2_avg and col_avg of row_a vs row_b with its 95 %
    interval, over the seeds both finished, and those seeds."""
    sweep_a = Path(sweep_a)
    sweep_b = sweep_a if sweep_b is None else Path(sweep_b)
    ours, theirs = _finished_seeds(sweep_a, row_a), _finished_seeds(sweep_b, row_b)
    seeds = sorted(set(ours) & set(theirs))
    if not seeds:
        raise TableError(f"{row_a} ({sweep_a}) and {row_b} ({sweep_b}) have no finished seed in common "
                         f"({sorted(ours)} and {sorted(theirs)})")
    names = SAME_SCENES + ("data_seed",)
    for s in seeds:
        a, b = _scenes(ours[s]), _scenes(theirs[s])
        if a != b:
            raise TableError(f"seed {s}: {ours[s]} and {theirs[s]} were scored on other scenes "
                             f"({dict(zip(names, a))} vs {dict(zip(names, b))})")
    out = []
    for split, prefix in (("test", ""), ("hard", HARD_PREFIX)):
        a = [per_scene_averages(ours[s], prefix) for s in seeds]
        b = [per_scene_averages(theirs[s], prefix) for s in seeds]
        row = {"split": split}
        for metric in ("l2_avg", "col_avg"):
            va, vb = np.stack([x[metric] for x in a]), np.stack([x[metric] for x in b])
            rel, lo, hi = paired_bootstrap(va, vb)
            row.update({f"{metric} A": va.mean(), f"{metric} B": vb.mean(), f"Δ {metric} %": format_change(rel, lo, hi)})
        out.append(row | {"seeds": " ".join(map(str, seeds))})
    return pd.DataFrame(out)
