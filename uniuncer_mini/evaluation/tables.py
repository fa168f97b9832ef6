"""Paper-like tables of a sweep folder, and comparisons across sweeps and with the paper.

    results/NAME/sweep.json + runs/<row>__seed<k>/{metrics.json, per_scene.npz}
        -> results/NAME/tables/{tab4, tab4_step, tab1, tab5, uncertainty}.{csv, md, tex}
           and, where every run was also scored on the hard split, {tab4, tab1, uncertainty}_hard

Every cell is mean ± s.d. over seeds; the best value of a column is bold. Beside each row: the
relative change of the average L2 and collision rate vs the baseline row, with a paired bootstrap
95 % interval (the same test scenes resampled for both rows, seeds paired), starred where it
excludes zero.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from ..files import atomic_write
from .metrics import HARD_PREFIX, HORIZONS

PAPER_DIR = Path(__file__).resolve().parents[2] / "results" / "paper"
HORIZON_NAMES = ("1s", "2s", "3s", "avg")
FLAG_COLUMNS = {"s_uncer": "S-Uncer", "d_uncer": "D-Uncer", "uncer_gate": "Uncer-Gate"}
UNCERTAINTY = ("nll", "crps", "cov50", "cov90", "miscal", "spearman", "cov50_recal", "cov90_recal",
               "cov50_recal_both", "cov90_recal_both")
BOOTSTRAP_SAMPLES = 2000
HARD_TABLES = ("tab4", "tab1", "uncertainty")  # the tables that also get a block on the hard split


class TableError(ValueError):
    """A sweep folder that cannot be tabulated; the message names the file."""


def metric_names(kind: str, suffix: str = "") -> list[str]:
    return [f"{kind}_{h}{suffix}" for h in HORIZON_NAMES]


def load_sweep(sweep: Path) -> tuple[dict, pd.DataFrame]:
    """(sweep.json, one DataFrame row per finished run: row, seed and its metrics)."""
    sweep = Path(sweep)
    try:
        info = json.loads((sweep / "sweep.json").read_text())
        rows, seeds = info["grid"]["rows"], info["seeds"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TableError(f"{sweep}: not a sweep folder ({sweep / 'sweep.json'}: {type(err).__name__}: {err})") from None
    records = []
    for row in rows:
        for seed in seeds:
            path = sweep / "runs" / f"{row['name']}__seed{seed}" / "metrics.json"
            if path.exists():
                try:
                    records.append({"row": row["name"], "seed": seed, **json.loads(path.read_text())})
                except ValueError as err:
                    raise TableError(f"{path}: corrupt ({err})") from None
    if not records:
        raise TableError(f"{sweep}: no finished run (no runs/*/metrics.json)")
    return info, pd.DataFrame(records)


def per_scene_averages(run_folder: Path, prefix: str = "") -> dict:
    """Per test scene, its contribution to l2_avg and col_avg (ST-P3): their means over scenes are
    exactly the metrics, so resampling scenes resamples the metrics. prefix: HARD_PREFIX for the
    hard split's scenes."""
    path = run_folder / "per_scene.npz"
    try:
        with np.load(path) as z:
            l2, col = z[prefix + "l2"], 100.0 * (z[prefix + "collision"] & ~z[prefix + "expert_collision"])
    except Exception as err:  # truncated, not an npz, missing arrays
        raise TableError(f"{path}: unreadable ({type(err).__name__}: {err})") from None
    return {name: np.mean([v[:, :h].mean(1) for h in HORIZONS], axis=0) for name, v in (("l2_avg", l2), ("col_avg", col))}


def paired_bootstrap(a: np.ndarray, b: np.ndarray, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0):
    """Relative change (%) of mean(a) vs mean(b) and its bootstrap 95 % interval. a, b: (seeds,
    scenes) per-scene values of the same seeds and scenes; scenes are resampled, paired."""
    base = b.mean()
    if base == 0:
        return float("nan"), float("nan"), float("nan")
    idx = np.random.default_rng(seed).integers(0, a.shape[1], (samples, a.shape[1]))
    ra, rb = a[:, idx].mean(axis=(0, 2)), b[:, idx].mean(axis=(0, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = 100 * (ra - rb) / rb
    lo, hi = np.nanpercentile(rel, [2.5, 97.5])
    return float(100 * (a.mean() - base) / base), float(lo), float(hi)


def changes_vs_baseline(sweep: Path, info: dict, baseline: str | None = None, prefix: str = "") -> pd.DataFrame:
    """Per row: relative change (%) of l2_avg and col_avg vs the baseline row (default: the grid's
    first non-context row), paired bootstrap CI over test scenes; prefix: HARD_PREFIX for the hard split."""
    return paired_changes(sweep, info, lambda folder: per_scene_averages(folder, prefix), baseline)


def paired_changes(sweep: Path, info: dict, per_unit, baseline: str | None = None) -> pd.DataFrame:
    """Per row: d_<metric>, d_<metric>_lo, d_<metric>_hi, the relative change (%) vs the baseline
    row (default: the grid's first non-context row) with its paired bootstrap 95 % interval;
    per_unit(run folder) -> {metric: (units,) per-unit values whose mean is the metric} (test
    scenes, or two-stage groups), resampled paired over units and seeds."""
    rows = info["grid"]["rows"]
    baseline = baseline or next(r["name"] for r in rows if not r.get("context"))
    out = {}
    for row in rows:
        # finished runs only (metrics.json, written last), as the means: a failed run keeps its per_scene.npz
        seeds = [s for s in info["seeds"] if all((sweep / "runs" / f"{n}__seed{s}" / f).exists()
                                                 for n in (row["name"], baseline) for f in ("metrics.json", "per_scene.npz"))]
        if not seeds:
            continue
        ours = [per_unit(sweep / "runs" / f"{row['name']}__seed{s}") for s in seeds]
        base = [per_unit(sweep / "runs" / f"{baseline}__seed{s}") for s in seeds]
        cells = {}
        for metric in ours[0]:
            rel, lo, hi = paired_bootstrap(np.stack([o[metric] for o in ours]), np.stack([b[metric] for b in base]))
            cells.update({f"d_{metric}": rel, f"d_{metric}_lo": lo, f"d_{metric}_hi": hi})
        out[row["name"]] = cells
    return pd.DataFrame(out).T


def seeds_phrase(runs: pd.DataFrame) -> str:
    """The seeds a table's means are over, for its caption: "3 seeds (0, 1, 2)", and the rows
    that finished fewer, by name ("; sensor_perception_b: 0, 1 only")."""
    seeds = sorted(runs["seed"].unique())
    phrase = f"{len(seeds)} seed{'s' if len(seeds) > 1 else ''} ({', '.join(map(str, seeds))})"
    fewer = [f"{row}: {', '.join(map(str, sorted(g)))} only" for row, g in runs.groupby("row", sort=False)["seed"]
             if g.nunique() < len(seeds)]
    return phrase + "".join(f"; {f}" for f in fewer)


def _fmt(mean: float, sd: float, n: int, digits: int) -> str:
    if mean != mean:
        return "-"
    return f"{mean:.{digits}f}" if n < 2 else f"{mean:.{digits}f} ± {sd:.{digits}f}"


def format_change(rel, lo, hi) -> str:
    """A change in % with its interval, * where the interval excludes 0; - where there is none."""
    if rel != rel:
        return "-"
    star = "*" if lo > 0 or hi < 0 else ""
    return f"{rel:+.1f} [{lo:+.1f}, {hi:+.1f}]{star}"


def build_table(info: dict, runs: pd.DataFrame, changes: pd.DataFrame, metrics: list[str], better: dict,
                flags: bool, include_context: bool, digits: int = 3,
                prefix: str = "") -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """(display table of strings, numeric table, {column: best row label}). better: metric ->
    "min" | "max" | a nominal value (closest wins); prefix: read the metrics prefix + name (the
    hard split's), shown under their plain names."""
    grid_rows = [r for r in info["grid"]["rows"] if include_context or not r.get("context")]
    baseline = next(r["name"] for r in info["grid"]["rows"] if not r.get("context"))
    grouped = runs.groupby("row")
    display, numeric, best = {}, {}, {}
    for row in grid_rows:
        if row["name"] not in grouped.groups:
            continue
        g = grouped.get_group(row["name"])
        cells, nums = {}, {"n_seeds": len(g)}
        if flags:
            config = row["config"]
            cells.update({label: "✓" if config.get(flag) else "" for flag, label in FLAG_COLUMNS.items()})
        for m in metrics:
            values = pd.to_numeric(g[prefix + m], errors="coerce") if prefix + m in g else pd.Series([np.nan])
            mean = float(values.mean())
            sd = float(values.std(ddof=1)) if len(values) > 1 else 0.0
            cells[m], nums[m], nums[m + "_sd"] = _fmt(mean, sd, len(g), digits), mean, sd
        if row["name"] == baseline:
            cells.update({f"Δ {m} %": "baseline" for m in ("l2_avg", "col_avg") if m in metrics})
        elif row["name"] in changes.index:
            c = changes.loc[row["name"]]
            for metric in ("l2_avg", "col_avg"):
                if metric in metrics:
                    cells[f"Δ {metric} %"] = format_change(c[f"d_{metric}"], c[f"d_{metric}_lo"], c[f"d_{metric}_hi"])
                    nums.update({k: c[k] for k in (f"d_{metric}", f"d_{metric}_lo", f"d_{metric}_hi")})
        display[row["label"]], numeric[row["label"]] = cells, nums
    display, numeric = pd.DataFrame(display).T, pd.DataFrame(numeric).T
    for m, rule in better.items():
        col = numeric[m].dropna() if m in numeric else pd.Series(dtype=float)
        if len(col) > 1 and col.nunique() > 1:
            best[m] = (col.idxmin() if rule == "min" else col.idxmax() if rule == "max"
                       else (col - rule).abs().idxmin())
    return display, numeric, best


def _write(tables_dir: Path, name: str, display: pd.DataFrame, numeric: pd.DataFrame, best: dict, caption: str) -> dict:
    md_frame = display.copy()
    for col, label in best.items():
        md_frame.loc[label, col] = f"**{md_frame.loc[label, col]}**"
    markdown = f"{caption}\n\n{md_frame.to_markdown()}\n"
    styler = display.style.apply(lambda s: ["font-weight: bold" if best.get(s.name) == i else "" for i in s.index])
    latex = styler.to_latex(hrules=True, caption=caption.replace("%", r"\%").replace("±", r"$\pm$"),
                            label=f"tab:{name}", convert_css=True, position="htbp")
    latex = latex.replace("±", r"$\pm$").replace("✓", r"\checkmark").replace("Δ", r"$\Delta$").replace("%", r"\%")
    for suffix, text in (("md", markdown), ("tex", latex), ("csv", numeric.to_csv(index_label="method"))):
        atomic_write(tables_dir / f"{name}.{suffix}", lambda tmp, text=text: Path(tmp).write_text(text))
    return {"markdown": markdown, "display": display, "numeric": numeric}


def compile_tables(sweep) -> dict:
    """Write the sweep's tables; returns {name: {"markdown", "display", "numeric"}}."""
    sweep = Path(sweep)
    info, runs = load_sweep(sweep)
    if "epdms" in runs:   # a two-stage sweep (navhard_tables imports this module, hence here)
        from . import navhard_tables
        return navhard_tables.compile_tables(sweep, info, runs)
    changes = changes_vs_baseline(sweep, info)
    scenes = int(runs["test_scenes"].max())
    base = (f"{{layout}}: {info['grid']['title']}. Mean ± s.d. over {seeds_phrase(runs)}, "
            f"{scenes} test scenes, preset {info['preset']}.")
    delta = (" Δ: change of the average vs the baseline row in %, [paired bootstrap 95 % interval over test "
             "scenes, seeds paired: it does not cover seed-to-seed variance, the s.d. does]; * where the interval "
             "excludes 0.")
    layouts = {"tab4": "Tab. 4 layout", "tab4_step": "Tab. 4 layout, per step", "tab1": "Tab. 1 layout",
               "tab5": "Tab. 5 layout", "uncertainty": "Uncertainty scores"}
    l2, col = metric_names("l2"), metric_names("col")
    lower = {m: "min" for m in l2 + col}
    specs = {
        "tab4": (l2 + col, lower, True, False, " L2 in m, collision rate in %, ST-P3 convention." + delta),
        "tab4_step": (metric_names("l2", "_step") + metric_names("col", "_step"),
                      {m: "min" for m in metric_names("l2", "_step") + metric_names("col", "_step")}, True, False,
                      " Per-step convention (the value at t)."),
        "tab1": (l2 + col, lower, False, True, " L2 in m, collision rate in %, ST-P3 convention." + delta),
        "tab5": (["params_m", "fps"], {"fps": "max"}, False, True, " Parameters in millions; frames per second at "
                 "batch 1 on this machine's CPU (one thread in a sweep)."),
        "uncertainty": ([f"{br}_{k}" for br in ("map", "agent") for k in UNCERTAINTY],
                        {**{f"{br}_{k}": "min" for br in ("map", "agent") for k in ("nll", "crps", "miscal")},
                         **{f"{br}_spearman": "max" for br in ("map", "agent")},
                         **{f"{br}_cov{p}{r}": p / 100 for br in ("map", "agent") for p in (50, 90) for r in ("", "_recal", "_recal_both")}},
                        False, False, " Laplace heads only: NLL, CRPS (m), coverage of the central 50 / 90 % "
                        "intervals, miscalibration area, Spearman correlation of b with the true noise scale; "
                        "_recal: the coverage with b times one factor per branch fitted on the validation scenes "
                        "(runs made before it have none); _recal_both: one factor per branch fitted on the "
                        "validation scenes of both splits, the least worst miss over both (runs before stop 40 have none)."),
    }
    blocks = [("", changes, "")]
    if HARD_PREFIX + "l2_avg" in runs and runs[HARD_PREFIX + "l2_avg"].notna().all():
        blocks.append((HARD_PREFIX, changes_vs_baseline(sweep, info, prefix=HARD_PREFIX),
                       f" Hard block: {int(runs[HARD_PREFIX + 'test_scenes'].max())} held-out stage2 scenes (the "
                       "hard sensor: phantoms, duplicates, smears, larger noise)."))
    written = {}
    for prefix, block_changes, block_note in blocks:
        for name, (metrics, better, flags, context, note) in specs.items():
            if prefix and name not in HARD_TABLES:
                continue
            display, numeric, best = build_table(info, runs, block_changes, metrics, better, flags, context, prefix=prefix)
            if name == "uncertainty":
                display = display[[c for c in display.columns if (display[c] != "-").any()]]
                if display.empty:
                    continue
            key = name + ("_hard" if prefix else "")
            written[key] = _write(sweep / "tables", key, display, numeric, best,
                                  base.format(layout=layouts[name]) + note + block_note)
    names = {r["name"] for r in info["grid"]["rows"]}
    if set(LADDER) <= names and set(LADDER) <= set(runs["row"]):
        display, numeric = ladder_table(sweep, info, runs)
        written["ladder"] = _write(sweep / "tables", "ladder", display, numeric, {}, base.format(layout="The ladder") + (
            " Δ vs the ego-status MLP in % [paired bootstrap 95 % interval], * where it excludes 0; gap recovered: "
            "(ego MLP - row) / (ego MLP - planner on ground truth), in %."))
    display, numeric = pairs_table(sweep, info)
    if not display.empty:
        written["pairs"] = _write(sweep / "tables", "pairs", display, numeric, {}, base.format(layout="Pairs") + (
            " Each row against the row it names: change of the averages in % [paired bootstrap 95 % interval], "
            "* where it excludes 0."))
    return written


LADDER = ("ego_mlp", "gt_perception")  # the ladder's ends: ego status alone, and the planner on ground truth


def ladder_table(sweep: Path, info: dict, runs: pd.DataFrame, digits: int = 3) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every row placed on the instrument ladder: its averages, the change vs the ego-status MLP
    (paired bootstrap), and the share of the gap from the ego-status MLP to the planner on ground
    truth that it recovers (100 %: as good as ground truth; below 0: worse than ego status alone)."""
    low, high = LADDER
    changes = changes_vs_baseline(sweep, info, low)
    means = runs.groupby("row")[["l2_avg", "col_avg"]].mean()
    display, numeric = {}, {}
    for row in info["grid"]["rows"]:
        name = row["name"]
        if name not in means.index:
            continue
        g = runs[runs["row"] == name]
        cells, nums = {}, {"n_seeds": len(g)}
        for m in ("l2_avg", "col_avg"):
            sd = float(g[m].std(ddof=1)) if len(g) > 1 else 0.0
            cells[m], nums[m], nums[m + "_sd"] = _fmt(float(g[m].mean()), sd, len(g), digits), float(g[m].mean()), sd
        for m in ("l2_avg", "col_avg"):
            if name == low:
                cells[f"Δ {m} vs ego MLP %"] = "reference"
            elif name in changes.index:
                c = changes.loc[name]
                cells[f"Δ {m} vs ego MLP %"] = format_change(c[f"d_{m}"], c[f"d_{m}_lo"], c[f"d_{m}_hi"])
                nums.update({f"{k}_vs_ego_mlp": c[k] for k in (f"d_{m}", f"d_{m}_lo", f"d_{m}_hi")})
            gap = means.loc[low, m] - means.loc[high, m]
            share = 100 * (means.loc[low, m] - means.loc[name, m]) / gap if gap else float("nan")
            cells[f"{m} gap recovered %"] = "-" if share != share else f"{share:.0f}"
            nums[f"{m}_gap_recovered"] = share
        display[row["label"]], numeric[row["label"]] = cells, nums
    return pd.DataFrame(display).T, pd.DataFrame(numeric).T


def pairs_table(sweep: Path, info: dict, changes=changes_vs_baseline,
                columns: dict | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Rows that name another row in `versus` (e.g. the sensor with its true b vs without): the
    change of the averages, paired bootstrap; changes(sweep, info, baseline) gives them (default
    over test scenes), columns: metric -> column name (default l2_avg, col_avg)."""
    columns = columns or {m: f"Δ {m} %" for m in ("l2_avg", "col_avg")}
    labels = {r["name"]: r["label"] for r in info["grid"]["rows"]}
    display, numeric = {}, {}
    for row in info["grid"]["rows"]:
        other = row.get("versus")
        if not other:
            continue
        versus = changes(sweep, info, other)
        if row["name"] not in versus.index:
            continue
        c = versus.loc[row["name"]]
        display[row["label"]] = {"versus": labels[other], **{name: format_change(c[f"d_{m}"], c[f"d_{m}_lo"], c[f"d_{m}_hi"])
                                                             for m, name in columns.items()}}
        numeric[row["label"]] = {"versus": other, **c.to_dict()}
    return pd.DataFrame(display).T, pd.DataFrame(numeric).T


def _interval(values: pd.Series) -> tuple[float, float]:
    """95 % t-interval of the mean over seeds; NaN with fewer than 2 seeds."""
    v = pd.to_numeric(values, errors="coerce").dropna()
    if len(v) < 2:
        return float("nan"), float("nan")
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))
    return float(v.mean() - half), float(v.mean() + half)


def compare_sweeps(a: Path, b: Path) -> pd.DataFrame:
    """Rows present in both sweeps, per metric: both means, the difference B - A, and whether the
    two 95 % intervals of the mean over seeds overlap."""
    (info_a, runs_a), (_, runs_b) = load_sweep(a), load_sweep(b)
    out = []
    for row in info_a["grid"]["rows"]:
        ga, gb = runs_a[runs_a["row"] == row["name"]], runs_b[runs_b["row"] == row["name"]]
        if ga.empty or gb.empty:
            continue
        for m in ("epdms", "epdms_stage1", "epdms_stage2") if "epdms" in runs_a else metric_names("l2") + metric_names("col"):
            (la, ha), (lb, hb) = _interval(ga[m]), _interval(gb[m])
            overlap = "n/a (one seed)" if la != la or lb != lb else ("yes" if la <= hb and lb <= ha else "no")
            out.append({"row": row["label"], "metric": m, "A": ga[m].mean(), "B": gb[m].mean(),
                        "B - A": gb[m].mean() - ga[m].mean(), "intervals overlap": overlap})
    if not out:
        raise TableError(f"{a} and {b} have no row in common")
    return pd.DataFrame(out)


def compare_with_paper(sweep: Path) -> pd.DataFrame:
    """Our rows beside the paper's: values, change vs each one's baseline, and whether ours goes
    in the paper's direction (or is inside noise: its bootstrap interval contains 0)."""
    info, runs = load_sweep(sweep)
    grid = info["grid"]
    if not grid.get("paper"):
        raise TableError(f"{sweep}: grid {grid['name']!r} names no paper table")
    if "epdms" in runs:
        from . import navhard_tables
        return navhard_tables.compare_with_paper(sweep)
    paper = pd.read_csv(PAPER_DIR / grid["paper"]).set_index("method")
    changes = changes_vs_baseline(sweep, info)
    baseline = next(r for r in grid["rows"] if not r.get("context"))
    out = []
    for row in grid["rows"]:
        if not row.get("paper_row") or row["name"] not in changes.index or row["paper_row"] not in paper.index:
            continue
        record = {"row": row["label"], "paper row": row["paper_row"]}
        for m in ("l2_avg", "col_avg"):
            ours = runs.loc[runs["row"] == row["name"], m].mean()
            p, p0 = paper.loc[row["paper_row"], m], paper.loc[baseline["paper_row"], m]
            rel_paper = 100 * (p - p0) / p0 if p0 else float("nan")
            c = changes.loc[row["name"]]
            rel, lo, hi = c[f"d_{m}"], c[f"d_{m}_lo"], c[f"d_{m}_hi"]
            if row["name"] == baseline["name"]:
                verdict = "baseline"
            elif rel_paper == 0 or rel_paper != rel_paper:
                verdict = "paper: no change" + ("; ours inside noise" if lo <= 0 <= hi else "; ours changes")
            elif lo <= 0 <= hi:
                verdict = "inside noise"
            else:
                verdict = "same" if np.sign(rel) == np.sign(rel_paper) else "opposite"
            record.update({f"ours {m}": ours, f"paper {m}": p, f"ours Δ{m} %": format_change(rel, lo, hi),
                           f"paper Δ{m} %": f"{rel_paper:+.1f}", f"{m} direction": verdict})
        out.append(record)
    return pd.DataFrame(out)


def _setup(info: dict, runs: pd.DataFrame) -> dict:
    """What a sweep was run with, beyond its rows: preset (and the schedule its runs recorded;
    "not recorded" for runs made before metrics.json held it), seeds, test scenes, threads."""
    schedules = runs["schedule"] if "schedule" in runs else pd.Series([None] * len(runs))
    return {"preset": info.get("preset"),
            "schedule": sorted({json.dumps(s, sort_keys=True) if isinstance(s, dict) else "not recorded" for s in schedules}),
            "seeds": sorted(int(x) for x in runs["seed"].unique()),
            "test scenes": sorted(int(x) for x in runs["test_scenes"].dropna().unique()),
            "torch threads": sorted(int(x) for x in runs["threads"].dropna().unique()) if "threads" in runs else []}


def setup_differences(a: Path, b: Path) -> list[str]:
    """Lines saying how two sweeps were set up differently, and what that means for a comparison."""
    (info_a, runs_a), (info_b, runs_b) = load_sweep(a), load_sweep(b)
    sa, sb = _setup(info_a, runs_a), _setup(info_b, runs_b)
    lines = [f"- {k}: {sa[k]} in A, {sb[k]} in B" for k in sa if sa[k] != sb[k]]
    if not lines:
        return ["Both sweeps have the same preset, schedule, seeds, test scenes and threads: a difference is the rows' own "
                "(or the code's, if it changed between the two)."]
    notes = []
    if sa["preset"] != sb["preset"] or sa["schedule"] != sb["schedule"] or sa["test scenes"] != sb["test scenes"]:
        notes.append("other presets or schedules train on other amounts of data for other epochs (and may test on "
                     "other scenes), so a difference of a row between A and B mixes the preset's effect with the "
                     "row's; only the differences between rows *within* each sweep (the tables' Δ columns) can be "
                     "attributed to the rows")
    if sa["seeds"] != sb["seeds"]:
        notes.append("other seeds: single-seed means carry seed-to-seed noise the intervals cannot show")
    if sa["torch threads"] != sb["torch threads"]:
        notes.append("other thread counts change timings (FPS) and, through floating-point order, metrics slightly")
    return ["**The two sweeps were set up differently:**", *lines, *[f"- so: {n}" for n in notes]]


def compare(a, b, out=None) -> str:
    """Write and return (markdown) the comparison of sweep a with sweep b, or with "paper"."""
    a = Path(a)
    table = compare_with_paper(a) if str(b) == "paper" else compare_sweeps(a, Path(b))
    name = "compare_paper" if str(b) == "paper" else f"compare_{Path(b).name}"
    folder = Path(out) if out else a / "tables"
    header = "" if str(b) == "paper" else "\n".join(setup_differences(a, Path(b))) + "\n\n"
    markdown = f"{a} (A) vs {b} (B)\n\n{header}{table.to_markdown(index=False, floatfmt='.3f')}\n"
    atomic_write(folder / f"{name}.md", lambda tmp: Path(tmp).write_text(markdown))
    atomic_write(folder / f"{name}.csv", lambda tmp: table.to_csv(tmp, index=False))
    return markdown
