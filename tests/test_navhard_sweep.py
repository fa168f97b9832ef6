"""A sweep on the two-stage benchmark end to end (smoke preset): constant velocity, the mini
DiffusionDrive and it with D-Uncer and the ego-status gate, trained on 4 s plans and scored by
EPDMS; issue 10's contract of per_scene.npz and metrics.json, the tables and the paper comparison."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uniuncer_mini.evaluation.epdms import SUB_METRICS, aggregate, group_scores
from uniuncer_mini.evaluation.navhard_tables import per_group_scores
from uniuncer_mini.experiment.runconfig import NAVHARD_PRESETS, RunConfig

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.xdist_group("navhard_sweep"), pytest.mark.slow]  # one process: the sweep fixture runs once
GRID = """title = "two-stage smoke"
paper = "tab3_navhard_ablation.csv"
benchmark = "navhard"
[[rows]]
name = "constant_velocity"
label = "Constant velocity"
planner = "constant_velocity"
context = true
[[rows]]
name = "diffusiondrive"
label = "DiffusionDrive"
paper_row = "DiffusionDrive"
planner = "diffusiondrive"
[[rows]]
name = "dd_full"
label = "+D-Uncer +Uncer-Gate"
paper_row = "+D-Uncer +Uncer-Gater"
planner = "diffusiondrive"
diffusion_status = "history"
d_uncer = true
uncer_gate = true
gate_target = "ego"
versus = "diffusiondrive"
"""


def test_the_navhard_presets_score_groups_with_4_s_plans():
    cfg = RunConfig(benchmark="navhard", preset="paper")
    assert cfg.horizon == 8 and RunConfig().horizon == 6
    assert cfg.resolved("test_scenes") == NAVHARD_PRESETS["paper"]["test_scenes"]
    assert RunConfig(benchmark="navhard", preset="paper", test_scenes=7).resolved("test_scenes") == 7


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    folder = tmp_path_factory.mktemp("navhard")
    grid = folder / "grid.toml"
    grid.write_text(GRID)
    env = {**os.environ, "UNIUNCER_CACHE": str(folder / "cache")}
    done = subprocess.run([sys.executable, "-m", "ablations", "run", str(grid), "--preset", "smoke", "--seeds", "0",
                           "--workers", "2", "--out", str(folder / "out")], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return folder / "out", done.stdout


def test_runs_follow_the_contract_of_issue_10(sweep):
    out, stdout = sweep
    assert "EPDMS" in stdout and "Tab. 2 / Tab. 3 layout" in stdout
    for row in ("constant_velocity", "diffusiondrive", "dd_full"):
        run = out / "runs" / f"{row}__seed0"
        metrics = json.loads((run / "metrics.json").read_text())
        with np.load(run / "per_scene.npz") as z:
            per_scene = {k: z[k] for k in z.files}
        contract = [f"sub_{m}" for m in SUB_METRICS] + ["stage", "group", "half", "distance"]
        assert set(contract) <= set(per_scene)
        n = len(per_scene["stage"])
        assert n == metrics["test_scenes"] * 20 and all(len(per_scene[k]) == n for k in contract)
        assert per_scene["plan"].shape == (n, 8, 2)
        assert np.isnan(per_scene["distance"][per_scene["stage"] == 1]).all()
        for m in SUB_METRICS:
            assert ((per_scene[f"sub_{m}"] >= 0) & (per_scene[f"sub_{m}"] <= 1)).all()
        keys = ["epdms", "epdms_stage1", "epdms_stage2"] + [f"stage{s}_{m}" for s in (1, 2) for m in SUB_METRICS]
        assert all(-1e-9 <= metrics[k] <= 100 + 1e-9 for k in keys), {k: metrics[k] for k in keys}
        recomputed = aggregate(per_scene)   # metrics.json is what the per-scene arrays say
        assert all(metrics[k] == pytest.approx(recomputed[k]) for k in keys)
        assert per_group_scores(run).mean() == pytest.approx(metrics["epdms"])
        assert group_scores(per_scene).shape == (metrics["test_scenes"],)


def test_the_tables_show_both_stages_and_compare_with_the_paper(sweep):
    out, _ = sweep
    table = (out / "tables" / "navhard.md").read_text()
    assert "DiffusionDrive — stage 1" in table and "DiffusionDrive — stage 2" in table and "baseline" in table
    assert "| D-Uncer" in table.replace("|:", "| ") or "D-Uncer" in table.splitlines()[2]
    assert "+D-Uncer +Uncer-Gate" in (out / "tables" / "pairs.md").read_text()
    env = {**os.environ, "UNIUNCER_CACHE": str(out.parent / "cache")}
    done = subprocess.run([sys.executable, "-m", "ablations", "compare", str(out), "paper"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "+D-Uncer +Uncer-Gater" in done.stdout and "28.7" in done.stdout   # the paper's final EPDMS of that row


def test_notebook_04_draws_the_two_stage_sweep(sweep, tmp_path):
    import jupytext
    import papermill
    notebooks = ROOT / "notebooks"
    papermill.execute_notebook(jupytext.read(notebooks / "04_ablation_tables.py"), str(tmp_path / "04.ipynb"),
                               parameters={"SWEEP": str(sweep[0])}, kernel_name="python3", language="python",
                               cwd=str(notebooks), progress_bar=False)
    executed = jupytext.read(tmp_path / "04.ipynb")
    cell = next(c for c in executed.cells if c.cell_type == "code" and "two_stage = " in c.source)
    assert any(o.get("data", {}).get("image/png") for o in cell.outputs)   # the EPDMS bars
