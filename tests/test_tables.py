"""The table compiler, the paired bootstrap and the comparisons, on hand-made sweeps."""
import json

import numpy as np
import pandas as pd
import pytest
from conftest import make_sweep

from uniuncer_mini.evaluation import tables


def test_the_caption_names_the_rows_with_fewer_seeds(tmp_path):
    make_sweep(tmp_path, {"baseline": [1.0, 1.2], "d_uncer": [0.8]})
    tab4 = tables.compile_tables(tmp_path)["tab4"]
    assert "over 2 seeds (0, 1); d_uncer: 0 only, 50 test scenes" in tab4["markdown"]
    assert tab4["numeric"].loc["+D-Uncer", "n_seeds"] == 1


def test_means_sd_and_bold(tmp_path):
    make_sweep(tmp_path, {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]})
    written = tables.compile_tables(tmp_path)
    numeric = pd.read_csv(tmp_path / "tables" / "tab4.csv", index_col="method")
    assert numeric.loc["Baseline", "l2_avg"] == pytest.approx(1.1)
    assert numeric.loc["Baseline", "l2_avg_sd"] == pytest.approx(np.std([1.0, 1.2], ddof=1))
    assert numeric.loc["+D-Uncer", "n_seeds"] == 2
    display = written["tab4"]["display"]
    assert display.loc["+D-Uncer", "D-Uncer"] == "✓" and display.loc["Baseline", "D-Uncer"] == ""
    assert display.loc["+D-Uncer", "l2_avg"] == "0.850 ± 0.071"
    md = (tmp_path / "tables" / "tab4.md").read_text()
    assert "**0.850 ± 0.071**" in md and "over 2 seeds (0, 1), 50 test scenes" in md
    tex = (tmp_path / "tables" / "tab4.tex").read_text()
    assert "\\toprule" in tex and "\\bottomrule" in tex and "\\bfseries 0.850 $\\pm$ 0.071" in tex
    # the change vs the baseline: (0.85 - 1.1) / 1.1, exact since every scene has the same value
    assert numeric.loc["+D-Uncer", "d_l2_avg"] == pytest.approx(100 * (0.85 - 1.1) / 1.1)
    assert "*" in display.loc["+D-Uncer", "Δ l2_avg %"]
    assert {"tab4", "tab4_step", "tab1", "tab5"} <= set(written)
    assert written["tab5"]["display"].loc["Baseline", "fps"] == "100.500 ± 0.707"


def test_the_hard_split_gets_its_own_block_where_every_run_was_scored_on_it(tmp_path):
    make_sweep(tmp_path / "stage1_only", {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]})
    assert "tab4_hard" not in tables.compile_tables(tmp_path / "stage1_only")
    make_sweep(tmp_path / "both", {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]}, hard={"baseline": 2.0, "d_uncer": 3.0})
    written = tables.compile_tables(tmp_path / "both")
    assert {"tab4_hard", "tab1_hard"} <= set(written)
    stage1, hard = written["tab4"]["numeric"], written["tab4_hard"]["numeric"]
    assert hard.loc["+D-Uncer", "l2_avg"] == pytest.approx(3 * stage1.loc["+D-Uncer", "l2_avg"]) == pytest.approx(2.55)
    # the hard block's change vs the baseline comes from the hard per-scene arrays: (2.55 - 2.2) / 2.2
    assert hard.loc["+D-Uncer", "d_l2_avg"] == pytest.approx(100 * (2.55 - 2.2) / 2.2)
    assert "Hard block: 50 held-out stage2 scenes" in (tmp_path / "both" / "tables" / "tab4_hard.md").read_text()


def test_the_changes_pair_finished_runs_only(tmp_path):
    """A failed run keeps its per_scene.npz but no metrics.json: it is in neither the means nor the Δ."""
    make_sweep(tmp_path, {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]})
    (tmp_path / "runs" / "d_uncer__seed1" / "metrics.json").unlink()
    numeric = tables.compile_tables(tmp_path)["tab4"]["numeric"]
    assert numeric.loc["+D-Uncer", "l2_avg"] == pytest.approx(0.8)
    assert numeric.loc["+D-Uncer", "d_l2_avg"] == pytest.approx(100 * (0.8 - 1.0) / 1.0)


def test_paired_bootstrap_known_difference():
    rng = np.random.default_rng(0)
    b = rng.gamma(2.0, 0.5, (3, 400))
    rel, lo, hi = tables.paired_bootstrap(b * 1.1, b)
    assert rel == pytest.approx(10.0) and lo == pytest.approx(10.0) and hi == pytest.approx(10.0)
    noise = b + rng.normal(0, 0.3, b.shape)           # no true difference: the interval holds 0
    rel, lo, hi = tables.paired_bootstrap(noise, b)
    assert lo < 0 < hi and hi - lo < 10
    shifted = b + 0.1 + rng.normal(0, 0.05, b.shape)  # a true +10 % (mean of b is 1.0)
    rel, lo, hi = tables.paired_bootstrap(shifted, b)
    assert lo > 5 and hi < 15


def test_compare_two_sweeps(tmp_path):
    make_sweep(tmp_path / "a", {"baseline": [1.0, 1.02], "d_uncer": [0.80, 0.82]})
    make_sweep(tmp_path / "b", {"baseline": [1.01, 1.03], "d_uncer": [0.60, 0.61]})
    markdown = tables.compare(tmp_path / "a", tmp_path / "b")
    table = pd.read_csv(tmp_path / "a" / "tables" / "compare_b.csv")
    avg = table[table["metric"] == "l2_avg"].set_index("row")
    assert avg.loc["Baseline", "intervals overlap"] == "yes"
    assert avg.loc["+D-Uncer", "intervals overlap"] == "no"
    assert avg.loc["+D-Uncer", "B - A"] == pytest.approx(0.605 - 0.81)
    assert "l2_avg" in markdown


def test_compare_with_the_paper(tmp_path):
    # ours: D-Uncer lowers L2 (as the paper: 0.61 -> 0.57) and raises collisions (as the paper: 0.08 -> 0.11)
    make_sweep(tmp_path, {"baseline": [1.0, 1.0], "d_uncer": [0.9, 0.9]}, col_step={"baseline": 5, "d_uncer": 1})
    tables.compare(tmp_path, "paper")
    table = pd.read_csv(tmp_path / "tables" / "compare_paper.csv").set_index("row")
    assert table.loc["+D-Uncer", "paper l2_avg"] == 0.57
    assert table.loc["+D-Uncer", "l2_avg direction"] == "same"
    assert table.loc["+D-Uncer", "col_avg direction"] == "same"
    make_sweep(tmp_path, {"baseline": [1.0, 1.0], "d_uncer": [1.1, 1.1]})
    tables.compare(tmp_path, "paper")
    table = pd.read_csv(tmp_path / "tables" / "compare_paper.csv").set_index("row")
    assert table.loc["+D-Uncer", "l2_avg direction"] == "opposite"


def test_not_a_sweep(tmp_path):
    with pytest.raises(tables.TableError, match="not a sweep folder"):
        tables.compile_tables(tmp_path)


def test_command_line_tables_and_compare(tmp_path, capsys):
    from ablations.__main__ import main
    make_sweep(tmp_path / "a", {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]})
    assert main(["tables", str(tmp_path / "a")]) == 0
    assert "## tab4" in capsys.readouterr().out
    assert main(["compare", str(tmp_path / "a"), "paper"]) == 0
    assert "+D-Uncer" in capsys.readouterr().out and (tmp_path / "a" / "tables" / "compare_paper.md").exists()
    assert main(["grids"]) == 0 and "nuscenes_ablation" in capsys.readouterr().out


def test_a_comparison_of_sweeps_set_up_differently_says_so_first(tmp_path):
    make_sweep(tmp_path / "a", {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]}, scenes=50)
    make_sweep(tmp_path / "b", {"baseline": [1.1, 1.0], "d_uncer": [0.9, 0.9]}, scenes=40)
    text = tables.compare(tmp_path / "a", tmp_path / "b")
    header = text.split("|")[0]
    assert "set up differently" in header and "test scenes: [50] in A, [40] in B" in header
    assert "within* each sweep" in header
    make_sweep(tmp_path / "c", {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9]}, scenes=50)
    assert "same preset, schedule, seeds, test scenes and threads" in tables.compare(tmp_path / "a", tmp_path / "c")
    for path in (tmp_path / "c").glob("runs/*/metrics.json"):   # the same preset, run after its schedule changed
        path.write_text(json.dumps({**json.loads(path.read_text()), "schedule": {"epochs": 3}}))
    header = tables.compare(tmp_path / "a", tmp_path / "c").split("|")[0]
    assert """schedule: ['not recorded'] in A, ['{"epochs": 3}'] in B""" in header and "within* each sweep" in header


def test_the_ladder_places_every_row_between_ego_status_and_ground_truth(tmp_path):
    rows = [{"name": "ego_mlp", "label": "Ego MLP", "config": {"planner": "ego_mlp"}, "context": True},
            {"name": "sensor_perception", "label": "Sensor", "config": {}, "context": True},
            {"name": "sensor_perception_b", "label": "Sensor + b", "config": {}, "context": True,
             "versus": "sensor_perception"},
            {"name": "gt_perception", "label": "Ground truth", "config": {}, "context": True},
            {"name": "baseline", "label": "Baseline", "config": {}, "context": False}]
    make_sweep(tmp_path, {"ego_mlp": [1.0, 1.0], "sensor_perception": [0.8, 0.8], "sensor_perception_b": [0.7, 0.7],
                          "gt_perception": [0.6, 0.6], "baseline": [0.9, 0.7]}, rows=rows)
    written = tables.compile_tables(tmp_path)
    ladder = written["ladder"]["numeric"]
    assert ladder.loc["Baseline", "l2_avg_gap_recovered"] == pytest.approx(50.0)      # (1.0 - 0.8) / (1.0 - 0.6)
    assert ladder.loc["Ground truth", "l2_avg_gap_recovered"] == pytest.approx(100.0)
    assert ladder.loc["Baseline", "d_l2_avg_vs_ego_mlp"] == pytest.approx(-20.0)
    pairs = written["pairs"]["numeric"]
    assert pairs.loc["Sensor + b", "versus"] == "sensor_perception"
    assert pairs.loc["Sensor + b", "d_l2_avg"] == pytest.approx(100 * (0.7 - 0.8) / 0.8)
    assert (tmp_path / "tables" / "ladder.md").exists()


def test_a_row_paired_with_a_row_of_another_sweep(tmp_path, capsys):
    """Exact changes where every scene has the same value: (0.9 - 1.2) / 1.2 on the seed both
    finished (seed 1 of B is missing), the hard split's from its own arrays; other scenes are refused."""
    from ablations.__main__ import main
    from uniuncer_mini.evaluation.pair import pair_rows
    make_sweep(tmp_path / "a", {"baseline": [1.0, 0.9], "d_uncer": [0.8, 0.9]}, hard={"baseline": 2.0, "d_uncer": 3.0})
    make_sweep(tmp_path / "b", {"baseline": [1.2]}, hard={"baseline": 1.0})
    table = pair_rows(tmp_path / "a", "d_uncer", "baseline", tmp_path / "b").set_index("split")
    assert table.loc["test", "seeds"] == "0" and table.loc["test", "l2_avg A"] == pytest.approx(0.8)
    assert table.loc["test", "Δ l2_avg %"] == f"{100 * (0.8 - 1.2) / 1.2:+.1f} [-33.3, -33.3]*"
    assert table.loc["hard", "Δ l2_avg %"].startswith(f"{100 * (2.4 - 1.2) / 1.2:+.1f}")
    assert main(["pair", str(tmp_path / "a"), "d_uncer", "baseline"]) == 0
    out = capsys.readouterr().out   # one sweep: both seeds, (0.85 - 0.95) / 0.95; no collisions: no change to give
    assert "-10.5 [-10.5, -10.5]*" in out and "| -  " in out and "nan" not in out
    make_sweep(tmp_path / "c", {"baseline": [1.2]}, scenes=40, hard={"baseline": 1.0})
    with pytest.raises(tables.TableError, match="other scenes"):
        pair_rows(tmp_path / "a", "d_uncer", "baseline", tmp_path / "c")
    with pytest.raises(SystemExit):
        main(["pair", str(tmp_path / "a"), "no_such_row", "baseline"])
    assert "no row 'no_such_row'" in capsys.readouterr().err
