"""Each notebook runs headlessly through papermill with small parameters."""
from pathlib import Path

import jupytext
import papermill
import pytest
from conftest import ROWS, make_sweep

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
# "{tmp}" is replaced by the test's temporary folder
SMOKE = {
    "01_synthetic_world": {"N_STATS": 40, "SEED": 1, "SCENE": 0},
    "02_model_walkthrough": {"PRESET": "smoke", "OUT": "{tmp}/model", "BATCH": 2, "SCENE": 1},
    "03_train_and_evaluate": {"S_UNCER": True, "D_UNCER": True, "UNCER_GATE": True, "PRESET": "smoke",
                              "OUT": "{tmp}/run", "PROGRESS": False, "SHOW_SCENES": 2},
    "04_ablation_tables": {"SWEEP": "{tmp}/sweep"},
    "05_uncertainty_analysis": {"RUN_DIR": "", "BASELINE_DIR": "", "PRESET": "smoke", "OUT": "{tmp}/models",
                                "SCENES": 24, "SHOW": 2},
}


def _execute(name, parameters, out):
    nb = jupytext.read(NOTEBOOKS / f"{name}.py")
    return papermill.execute_notebook(nb, str(out), parameters=parameters, kernel_name="python3", language="python",
                                      cwd=str(NOTEBOOKS), progress_bar=False)


def _sweep_with_a_noise_grid(folder):
    """The two ablation rows of make_sweep, and instrument rows at three noise multipliers."""
    rows = list(ROWS) + [{"name": "gt_perception", "label": "Ground truth", "config": {"perception": "ground_truth"},
                          "context": True}]
    l2 = {"baseline": [1.0, 1.2], "d_uncer": [0.8, 0.9], "gt_perception": [0.5, 0.5]}
    for mult in (0.0, 1.0, 2.0):
        world = {"world": {"noise_mult": mult}}
        rows += [{"name": f"sensor_x{mult:g}", "label": f"Sensor x{mult:g}", "config": {"perception": "sensor", **world},
                  "context": True},
                 {"name": f"sensor_b_x{mult:g}", "label": f"Sensor + b x{mult:g}", "context": True,
                  "config": {"perception": "sensor", "s_uncer": True, **world}, "versus": f"sensor_x{mult:g}"}]
        l2 |= {f"sensor_x{mult:g}": [0.5 + 0.1 * mult] * 2, f"sensor_b_x{mult:g}": [0.5 + 0.05 * mult] * 2}
    make_sweep(folder, l2, rows=rows)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SMOKE))
def test_notebook_runs(name, tmp_path):
    parameters = {k: v.replace("{tmp}", str(tmp_path)) if isinstance(v, str) else v for k, v in SMOKE[name].items()}
    if name == "04_ablation_tables":
        _sweep_with_a_noise_grid(tmp_path / "sweep")
    _execute(name, parameters, tmp_path / f"{name}.ipynb")
    executed = jupytext.read(tmp_path / f"{name}.ipynb")
    assert any(c.get("outputs") for c in executed.cells if c.cell_type == "code")
    if name == "04_ablation_tables":  # the figure of what knowing b is worth as noise grows
        cell = next(c for c in executed.cells if c.cell_type == "code" and "noisy = [" in c.source)
        assert any(o.get("data", {}).get("image/png") for o in cell.outputs)
    if name == "03_train_and_evaluate":  # the notebook and the command line give the same numbers
        import json

        from uniuncer_mini.experiment import run
        argv = ["--preset", "smoke", "--s-uncer", "--d-uncer", "--uncer-gate", "--out", str(tmp_path / "cli"), "--quiet"]
        assert run.main(argv) == 0
        nb, cli = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("run", "cli"))
        assert {k: v for k, v in nb.items() if k.startswith(("l2", "col"))} == \
               {k: v for k, v in cli.items() if k.startswith(("l2", "col"))}


@pytest.mark.parametrize("name, parameters, message", [
    ("01_synthetic_world", {"N_STATS": "many"}, "N_STATS"),
    ("03_train_and_evaluate", {"SEEDS": 3}, "unknown parameter 'SEEDS'"),
    ("03_train_and_evaluate", {"OPTIONS": {"epochs": 0}}, "epochs"),
    ("05_uncertainty_analysis", {"RUN_DIR": "nowhere"}, "has no best.pt"),
])
def test_notebook_rejects_bad_parameter(name, parameters, message, tmp_path):
    with pytest.raises(papermill.PapermillExecutionError, match=message):
        _execute(name, {**parameters, "OUT": str(tmp_path / "never")} if name.startswith("03") else parameters,
                 tmp_path / "bad.ipynb")
    assert not (tmp_path / "never").exists()


def test_every_notebook_has_a_smoke_run():
    assert {p.stem for p in NOTEBOOKS.glob("*.py")} == set(SMOKE)


@pytest.mark.parametrize("name", sorted(SMOKE))
def test_papermill_parses_every_parameter(name, tmp_path):
    nb = jupytext.read(NOTEBOOKS / f"{name}.py")
    cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    assigned = [line.split("=")[0].strip() for line in cell.source.splitlines() if line and not line.startswith("#")]
    path = tmp_path / f"{name}.ipynb"
    jupytext.write(nb, path)
    assert list(papermill.inspect_notebook(str(path))) == assigned


def test_committed_reference_notebooks_have_no_outputs():
    import nbformat
    for path in sorted((NOTEBOOKS.parent / "results" / "reference").glob("**/runs/*/notebook.ipynb")):
        nb = nbformat.read(path, as_version=4)
        assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), path


def test_a_jupytext_round_trip_leaves_every_notebook_byte_identical():
    """What JupyterLab's jupytext contents manager does on a save: read, write. The committed
    headers carry their metadata filter, so no version stamp is added and nothing changes."""
    for path in sorted(NOTEBOOKS.glob("*.py")):
        assert jupytext.writes(jupytext.read(path), fmt="py:percent") == path.read_text(), path.name
        header = path.read_text().split("# ---", 2)[1]
        assert "jupytext_version:" not in header and "display_name: Python 3 (ipykernel)" in header, path.name


def test_the_environment_opens_notebooks_as_notebooks():
    """The JupyterLab settings override the Makefile installs: .py files open as notebooks."""
    import json
    import sys
    ours = json.loads((NOTEBOOKS.parent / "jupyter" / "overrides.json").read_text())
    viewers = ours["@jupyterlab/docmanager-extension:plugin"]["defaultViewers"]
    assert viewers["python"] == "Jupytext Notebook"
    installed = Path(sys.prefix) / "share" / "jupyter" / "lab" / "settings" / "overrides.json"
    if sys.prefix != sys.base_prefix and (Path(sys.prefix).parent / "Makefile").exists():  # the project's .venv
        assert json.loads(installed.read_text()) == ours
    makefile = (NOTEBOOKS.parent / "Makefile").read_text()
    assert "jupyter/overrides.json" in makefile and "\nlab:" in makefile
    assert ".ipynb_checkpoints/" in (NOTEBOOKS.parent / ".gitignore").read_text().splitlines()
