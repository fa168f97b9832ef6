"""The sweep runner end to end with the smoke preset, resume after a kill, failures, the lock,
bad grids and arguments."""
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import copy_smoke_world

from ablations import __main__ as cli
from ablations.grid import GridError, available, load_grid
from ablations.runner import Run, is_complete, plan_runs, run_sweep, sweep_lock
from uniuncer_mini.world.config import DATASET_FORMAT

ROOT = Path(__file__).resolve().parent.parent
TWO_ROWS = """title = "two rows"
paper = "tab4_nuscenes_ablation.csv"
[[rows]]
name = "baseline"
label = "Baseline"
paper_row = "SparseDrive"
[[rows]]
name = "d_uncer"
label = "+D-Uncer"
paper_row = "+D-Uncer"
d_uncer = true
"""

# rows without perception to train: the runner's notebook 03 takes seconds for each
PERCEPTION_FREE_ROWS = """title = "rows without perception"
paper = "tab4_nuscenes_ablation.csv"
[[rows]]
name = "constant_velocity"
label = "Constant velocity"
planner = "constant_velocity"
[[rows]]
name = "ego_mlp"
label = "Ego-status MLP"
planner = "ego_mlp"
"""


@pytest.fixture
def perception_free_rows(tmp_path):
    path = tmp_path / "perception_free_rows.toml"
    path.write_text(PERCEPTION_FREE_ROWS)
    return path


@pytest.fixture
def two_rows(tmp_path):
    path = tmp_path / "two_rows.toml"
    path.write_text(TWO_ROWS)
    return path


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory, smoke_world):
    return copy_smoke_world(smoke_world, tmp_path_factory.mktemp("cache"))


def _runner(args, cache, **kwargs):
    env = {**os.environ, "UNIUNCER_CACHE": str(cache)}
    return subprocess.Popen([sys.executable, "-m", "ablations", "run", *map(str, args)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def test_the_shipped_grids_load():
    assert {"nuscenes_ablation", "main", "factorial"} <= set(available())
    assert [r.name for r in load_grid("nuscenes_ablation").rows] == ["baseline", "s_uncer", "d_uncer", "s_d_uncer", "full"]
    assert len(load_grid("factorial").rows) == 8
    main = load_grid("main")
    assert main.baseline.name == "baseline" and [r.context for r in main.rows] == [True] * 5 + [False] * 2
    assert {"gt_perception", "sensor_perception", "sensor_perception_b"} <= {r.name for r in main.rows}
    noise = load_grid("noise_sweep")
    assert sorted({r.config.get("world", {}).get("noise_mult", 1.0) for r in noise.rows}) == [0, 0.5, 1, 2, 4]
    dd = load_grid("diffusiondrive")
    assert dd.baseline.name == "diffusiondrive" and {r.config.get("planner") for r in dd.rows if not r.context} == {"diffusiondrive"}


def test_grid_defaults_are_every_row_s_start_and_a_row_s_own_value_wins(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('title = "t"\n[defaults]\nplanner_ensemble = 3\ns_uncer = true\n'
                    '[[rows]]\nname = "a"\n[[rows]]\nname = "b"\ns_uncer = false\nd_uncer = true\n')
    a, b = load_grid(str(path)).rows
    assert a.config == {"planner_ensemble": 3, "s_uncer": True}
    assert b.config == {"planner_ensemble": 3, "s_uncer": False, "d_uncer": True}


@pytest.mark.parametrize("text, message", [
    ('title = "t"\n[[rows]]\nname = "a"\ncolour = "red"\n', "row 1 ('a'): unknown key 'colour'"),
    ('title = "t"\n[[rows]]\nname = "a"\ns_uncer = "yes"\n', "row 1 ('a'): RunConfig.s_uncer"),
    ('title = "t"\n[[rows]]\nname = "a"\n[[rows]]\nname = "a"\n', "row 2 ('a'): key 'name' repeats"),
    ('title = "t"\n[[rows]]\nname = "a"\nseed = 3\n', "key 'seed' is set by the runner"),
    ('title = "t"\n[[rows]]\nlabel = "no name"\n', "row 1: key 'name'"),
    ('title = "t"\nrows = 3\n', "needs at least one"),
    ('title = \n', "not valid TOML"),
    ('title = "t"\nbenchmark = "carla"\n[[rows]]\nname = "a"\n', "key 'benchmark' must be one of"),
    ('title = "t"\n[[rows]]\nname = "a"\nbenchmark = "navhard"\n', "key 'benchmark' is the grid's"),
    ('title = "t"\ndefaults = 3\n[[rows]]\nname = "a"\n', "key 'defaults' must be a table"),
    ('title = "t"\n[defaults]\ncolour = "red"\n[[rows]]\nname = "a"\n', "[defaults]: unknown key 'colour'"),
    ('title = "t"\n[defaults]\nseed = 1\n[[rows]]\nname = "a"\n', "[defaults]: key 'seed' is not a row's"),
    ('title = "t"\n[defaults]\ns_uncer = "yes"\n[[rows]]\nname = "a"\n', "row 1 ('a'): RunConfig.s_uncer"),
])
def test_malformed_grid_names_file_row_and_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(GridError) as err:
        load_grid(str(path))
    assert str(path) in str(err.value) and message in str(err.value)


def test_bad_arguments_exit_2_and_write_nothing(tmp_path, capsys, two_rows):
    out = tmp_path / "never"
    for argv in (["run", "no_such_grid"], ["run", "main", "--preset", "huge"], ["run", "main", "--workers", "0"],
                 ["run", "main", "--seeds", "1", "1"], ["run", "main", "--flag"], ["tables", str(tmp_path)]):
        with pytest.raises(SystemExit) as exit_:
            cli.main(argv + (["--out", str(out)] if argv[0] == "run" else []))
        assert exit_.value.code == 2, argv
    assert "unknown grid 'no_such_grid'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_sweep_end_to_end_then_resume_after_kill(tmp_path, two_rows, shared_cache):
    out = tmp_path / "sweep"
    proc = _runner([two_rows, "--preset", "smoke", "--seeds", "0", "--workers", "1", "--out", out], shared_cache,
                   start_new_session=True)
    done, interrupted = [], []
    deadline = time.time() + 240
    while time.time() < deadline and not (done and interrupted):  # one run finished, the other mid-training
        done, interrupted = list(out.glob("runs/*/metrics.json")), list(out.glob("runs/*/resume.pt"))
        time.sleep(0.1)
    assert len(done) == 1 and interrupted, "no run finished with the other one past its first epoch in time"
    os.killpg(proc.pid, signal.SIGKILL)          # the runner, its worker and the kernel
    proc.wait()
    before = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.json")}
    assert all(json.loads(p.read_text())["l2_avg"] > 0 for p in before)   # nothing half-written
    time.sleep(1.5)                               # let the orphaned kernel notice its parent is gone
    proc = _runner([two_rows, "--preset", "smoke", "--seeds", "0", "--workers", "2", "--out", out], shared_cache)
    log, _ = proc.communicate(timeout=400)
    assert proc.returncode == 0, log
    assert f"{len(before)} complete already" in log
    assert "(1 taking up an interrupted training)" in log
    runs = sorted(out.glob("runs/*/metrics.json"))
    assert len(runs) == 2
    for p, mtime in before.items():
        assert p.stat().st_mtime_ns == mtime      # not run twice
    assert all((p.parent / "notebook.ipynb").exists() for p in runs)
    assert (out / "tables" / "tab4.md").exists() and "+D-Uncer" in log
    # a third call has nothing to do
    proc = _runner([two_rows, "--preset", "smoke", "--seeds", "0", "--out", out], shared_cache)
    log, _ = proc.communicate(timeout=200)
    assert proc.returncode == 0 and "2 complete already, 0 to run" in log


class BadParameterRun(Run):
    """A run whose notebook gets a string where a boolean belongs."""

    def parameters(self):
        return {**super().parameters(), "S_UNCER": "yes"}


def _decoy_python3_kernel(folder: Path) -> Path:
    """A "python3" kernelspec that is not this environment's (as a JUPYTER_PATH of JupyterHub or an
    HPC module would put first): a kernel that dies at once."""
    spec = folder / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({"argv": [sys.executable, "-c", "raise SystemExit(3)"],
                                                  "display_name": "decoy", "language": "python"}))
    return folder


def test_a_failing_run_is_reported_while_the_others_finish(tmp_path, perception_free_rows, shared_cache, monkeypatch, capsys):
    """...and the runs use this interpreter's kernel even where a decoy "python3" kernelspec comes
    first on JUPYTER_PATH."""
    monkeypatch.setenv("UNIUNCER_CACHE", str(shared_cache))
    monkeypatch.setenv("JUPYTER_PATH", str(_decoy_python3_kernel(tmp_path / "decoy")))
    grid = load_grid(str(perception_free_rows))
    out = tmp_path / "sweep"
    good, bad = plan_runs(grid, "smoke", [0], out)
    bad = BadParameterRun(**{f.name: getattr(bad, f.name) for f in dataclasses.fields(Run)})
    failures = run_sweep(grid, [good, bad], out, workers=2, sweep_info={"preset": "smoke", "seeds": [0]})
    assert [f["run_id"] for f in failures] == [bad.run_id]
    assert "s_uncer" in failures[0]["error"] and Path(failures[0]["notebook"]).exists()
    assert is_complete(good) and not (bad.folder / "metrics.json").exists()
    assert "FAILED ego_mlp__seed0" in capsys.readouterr().out


def test_a_second_runner_is_refused(tmp_path, two_rows, capsys):
    out = tmp_path / "sweep"
    with sweep_lock(out):
        assert cli.main(["run", str(two_rows), "--preset", "smoke", "--out", str(out)]) == 2
    assert "another runner is working on" in capsys.readouterr().err
    assert not (out / "runs").exists()


def test_a_notebook_failing_after_its_metrics_leaves_the_run_incomplete(tmp_path, perception_free_rows, shared_cache, monkeypatch):
    import jupytext

    from ablations import runner
    monkeypatch.setenv("UNIUNCER_CACHE", str(shared_cache))
    notebook = jupytext.read(runner.NOTEBOOK)
    notebook.cells.append(jupytext.reads('raise RuntimeError("a cell after the run")', fmt="py:percent").cells[0])
    failing = tmp_path / "failing.py"
    jupytext.write(notebook, failing, fmt="py:percent")
    monkeypatch.setattr(runner, "NOTEBOOK", failing)
    grid = load_grid(str(perception_free_rows))
    run = plan_runs(grid, "smoke", [0], tmp_path / "sweep")[0]
    failures = run_sweep(grid, [run], tmp_path / "sweep", workers=1, sweep_info={"preset": "smoke", "seeds": [0]})
    assert "a cell after the run" in failures[0]["error"]
    assert not (run.folder / "metrics.json").exists() and not is_complete(run)


def test_when_every_run_fails_the_cause_is_the_last_line(tmp_path, two_rows, monkeypatch, capsys):
    failures = [{"run_id": f"{row}__seed0", "error": "ValueError: the cause", "notebook": str(tmp_path / "nb.ipynb")}
                for row in ("baseline", "d_uncer")]
    monkeypatch.setattr(cli, "run_sweep", lambda *args, **kwargs: failures)
    assert cli.main(["run", str(two_rows), "--preset", "smoke", "--out", str(tmp_path / "sweep")]) == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "2 run(s) failed" in last and "baseline__seed0: ValueError: the cause" in last


def test_a_run_made_under_an_older_preset_or_world_is_not_complete(tmp_path, two_rows, monkeypatch):
    from ablations import runner
    from uniuncer_mini.experiment.runconfig import PRESETS
    from uniuncer_mini.files import write_json
    run = plan_runs(load_grid(str(two_rows)), "smoke", [0], tmp_path / "sweep")[0]
    run.folder.mkdir(parents=True)
    write_json(run.folder / "config.json", run.config.to_dict())
    metrics = {k: 1.0 for k in runner.REQUIRED_METRICS["open_loop"]}
    current = {**metrics, "schedule": run.config.schedule, "dataset_format": DATASET_FORMAT}
    write_json(run.folder / "metrics.json", current)
    assert is_complete(run)
    write_json(run.folder / "metrics.json", metrics)                   # made before runs recorded it
    assert not is_complete(run)
    write_json(run.folder / "metrics.json", {**current, "dataset_format": DATASET_FORMAT - 1})  # an older world
    assert not is_complete(run)
    write_json(run.folder / "metrics.json", current)
    monkeypatch.setitem(PRESETS, "smoke", {**PRESETS["smoke"], "planner_epochs": 5})  # the preset changed since
    assert not is_complete(run)


def test_a_run_copied_from_another_sweep_or_made_by_older_or_newer_code_is_complete(tmp_path, two_rows):
    from ablations import runner
    from uniuncer_mini.files import write_json
    run = plan_runs(load_grid(str(two_rows)), "smoke", [0], tmp_path / "sweep")[0]
    run.folder.mkdir(parents=True)
    older = {k: v for k, v in run.config.to_dict().items() if k != "planner_ensemble"}
    write_json(run.folder / "config.json", {**older, "out": "/elsewhere/runs/baseline__seed0"})
    write_json(run.folder / "metrics.json", {**{k: 1.0 for k in runner.REQUIRED_METRICS["open_loop"]},
                                             "schedule": run.config.schedule, "dataset_format": DATASET_FORMAT})
    assert is_complete(run)
    write_json(run.folder / "config.json", {**older, "planner_ensemble": 3})  # a field set otherwise
    assert not is_complete(run)
    # newer code wrote a field this runner does not know (the checkout changed during a sweep)
    write_json(run.folder / "config.json", {**run.config.to_dict(), "fusion_of_the_future": "on"})
    assert is_complete(run)


def test_a_kernel_that_dies_while_starting_is_started_again(tmp_path, two_rows, monkeypatch):
    import papermill

    from ablations import runner
    run = plan_runs(load_grid(str(two_rows)), "smoke", [0], tmp_path / "sweep")[0]
    calls = []

    def flaky(*args, **kwargs):  # the port race of two kernels starting at once, then a notebook that runs
        calls.append(kwargs["kernel_name"])
        if len(calls) == 1:
            raise RuntimeError("Kernel died before replying to kernel_info")
    monkeypatch.setattr(papermill, "execute_notebook", flaky)
    monkeypatch.setattr(runner.time, "sleep", lambda s: None)
    result = runner.execute(run)
    assert len(calls) == 2 and "Kernel died" not in (result["error"] or "")
    calls.clear()

    def dead(*args, **kwargs):
        calls.append(kwargs["kernel_name"])
        raise RuntimeError("Kernel died before replying to kernel_info")
    monkeypatch.setattr(papermill, "execute_notebook", dead)
    result = runner.execute(run)                      # a kernel that never starts: a failed run, reported
    assert len(calls) == runner.KERNEL_STARTS and "Kernel died" in result["error"] and not result["ok"]
