"""Tables of a two-stage (navhard) sweep, laid out like the paper's Tab. 2 and Tab. 3: per row a
stage-1 and a stage-2 line of the nine sub-metrics and the stage EPDMS, and the final EPDMS with
its change vs the baseline row (paired bootstrap over groups, seeds paired); the rows that name
another in `versus` against it; and the rows beside the paper's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .epdms import SUB_METRICS, group_scores
from .tables import (FLAG_COLUMNS, PAPER_DIR, TableError, _fmt, format_change, _write, load_sweep, paired_changes,
                     pairs_table, seeds_phrase)

SCORES = ("epdms", "epdms_stage1", "epdms_stage2")


def is_navhard(runs: pd.DataFrame) -> bool:
    """A sweep scored on the two-stage benchmark (its runs' metrics.json hold the EPDMS)."""
    return "epdms" in runs


def per_group_scores(run_folder: Path) -> np.ndarray:
    """(G,) each group's score in % from a run's per_scene.npz: their mean is the run's EPDMS."""
    path = run_folder / "per_scene.npz"
    try:
        with np.load(path) as z:
            return 100 * group_scores({k: z[k] for k in z.files})
    except Exception as err:  # truncated, not an npz, missing arrays
        raise TableError(f"{path}: unreadable ({type(err).__name__}: {err})") from None


def epdms_changes(sweep: Path, info: dict, baseline: str | None = None) -> pd.DataFrame:
    """Per row: relative change (%) of the final EPDMS vs the baseline row (default: the grid's first
    non-context row) and its paired bootstrap 95 % interval over groups."""
    return paired_changes(sweep, info, lambda folder: {"epdms": per_group_scores(folder)}, baseline)


def stage_table(info: dict, runs: pd.DataFrame, changes: pd.DataFrame, flags: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(display, numeric): two lines per row (stage 1, stage 2): a ✓ column per module in `flags`
    (RunConfig field -> column name), the sub-metrics' means over seeds,
    the stage EPDMS and, on the stage-1 line, the final EPDMS (mean ± s.d.) and its Δ vs the baseline."""
    baseline = next(r["name"] for r in info["grid"]["rows"] if not r.get("context"))
    grouped = runs.groupby("row")
    display, numeric = {}, {}
    for row in info["grid"]["rows"]:
        if row["name"] not in grouped.groups:
            continue
        g = grouped.get_group(row["name"])
        for stage in (1, 2):
            label = f"{row['label']} — stage {stage}"
            cells = {name: ("✓" if row["config"].get(flag) else "") for flag, name in flags.items()}
            nums = {"n_seeds": len(g), "stage": stage}
            for m in SUB_METRICS:
                values = g[f"stage{stage}_{m}"]
                cells[m] = f"{values.mean():.1f}"
                nums[m], nums[m + "_sd"] = values.mean(), float(values.std(ddof=1)) if len(g) > 1 else 0.0
            for key, name in ((f"epdms_stage{stage}", "EPDMS (stage)"), ("epdms", "EPDMS")):
                sd = float(g[key].std(ddof=1)) if len(g) > 1 else 0.0
                shown = stage == 1 or name == "EPDMS (stage)"
                cells[name] = _fmt(float(g[key].mean()), sd, len(g), 1) if shown else ""
                nums[key], nums[key + "_sd"] = float(g[key].mean()), sd
            if stage == 2:
                cells["Δ EPDMS %"] = ""
            elif row["name"] == baseline:
                cells["Δ EPDMS %"] = "baseline"
            elif row["name"] in changes.index:
                c = changes.loc[row["name"]]
                cells["Δ EPDMS %"] = format_change(c["d_epdms"], c["d_epdms_lo"], c["d_epdms_hi"])
                nums.update(c.to_dict())
            display[label], numeric[label] = cells, nums
    return pd.DataFrame(display).T, pd.DataFrame(numeric).T


def compile_tables(sweep: Path, info: dict, runs: pd.DataFrame) -> dict:
    """Write the sweep's tables: `navhard` (Tab. 2 / Tab. 3 layout, a flag column for each module
    the grid turns on) and `pairs`; returns {name: {"markdown", "display", "numeric"}}."""
    changes = epdms_changes(sweep, info)
    caption = (f"{{layout}}: {info['grid']['title']}. Mean over {seeds_phrase(runs)}, "
               f"{int(runs['test_scenes'].max())} groups, preset {info['preset']}, human filter on stage 1: "
               f"{runs['human_filter'].iloc[0]} variant. Sub-metrics (means over seeds; their s.d. in the csv) and EPDMS in %; EPDMS mean ± s.d.; "
               "Δ: change of the final EPDMS vs the baseline row in % [paired bootstrap 95 % interval over groups, "
               "seeds paired]; * where the interval excludes 0.")
    flags = {f: name for f, name in FLAG_COLUMNS.items() if any(r["config"].get(f) for r in info["grid"]["rows"])}
    display, numeric = stage_table(info, runs, changes, flags)
    best = {"EPDMS": numeric.loc[numeric["stage"] == 1, "epdms"].idxmax()} if len(numeric) > 2 else {}
    written = {"navhard": _write(sweep / "tables", "navhard", display, numeric, best,
                                 caption.format(layout="Tab. 2 / Tab. 3 layout"))}
    display, numeric = pairs_table(sweep, info, epdms_changes, {"epdms": "Δ EPDMS %"})
    if not display.empty:
        written["pairs"] = _write(sweep / "tables", "pairs", display, numeric, {}, caption.format(layout="Pairs"))
    return written


def compare_with_paper(sweep: Path) -> pd.DataFrame:
    """Our rows beside the paper's: the three EPDMS figures, the final EPDMS's change vs each one's
    baseline row, and whether ours goes the paper's way (or is inside noise: its interval holds 0)."""
    info, runs = load_sweep(sweep)
    grid = info["grid"]
    paper = pd.read_csv(PAPER_DIR / grid["paper"])
    stage1 = paper[paper["stage"] == "Stage 1"].set_index("method")
    stage2 = paper[paper["stage"] == "Stage 2"].set_index("method")
    changes = epdms_changes(sweep, info)
    baseline = next(r for r in grid["rows"] if not r.get("context"))
    out = []
    for row in grid["rows"]:
        if not row.get("paper_row") or row["name"] not in changes.index or row["paper_row"] not in stage1.index:
            continue
        ours = runs[runs["row"] == row["name"]]
        p, p0 = stage1.loc[row["paper_row"], "epdms"], stage1.loc[baseline["paper_row"], "epdms"]
        rel_paper = 100 * (p - p0) / p0
        c = changes.loc[row["name"]]
        if row["name"] == baseline["name"]:
            verdict = "baseline"
        elif c["d_epdms"] != c["d_epdms"]:
            verdict = "-"   # the baseline scores 0: no relative change
        elif c["d_epdms_lo"] <= 0 <= c["d_epdms_hi"]:
            verdict = "inside noise"
        else:
            verdict = "same" if np.sign(c["d_epdms"]) == np.sign(rel_paper) else "opposite"
        out.append({"row": row["label"], "paper row": row["paper_row"],
                    **{f"ours {k}": ours[k].mean() for k in SCORES},
                    "paper epdms": p, "paper epdms_stage1": stage1.loc[row["paper_row"], "epdms_stage"],
                    "paper epdms_stage2": stage2.loc[row["paper_row"], "epdms_stage"],
                    "ours ΔEPDMS %": format_change(c["d_epdms"], c["d_epdms_lo"], c["d_epdms_hi"]),
                    "paper ΔEPDMS %": f"{rel_paper:+.1f}", "direction": verdict})
    if not out:
        raise TableError(f"{sweep}: no row with a paper_row has finished")
    return pd.DataFrame(out)
