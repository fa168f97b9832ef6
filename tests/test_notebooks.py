"""Each notebook runs headlessly through papermill with small parameters."""
from pathlib import Path

import jupytext
import papermill
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SMOKE = {"01_synthetic_world": {"N_STATS": 40, "SEED": 1, "SCENE": 0}}


@pytest.mark.parametrize("name", sorted(SMOKE))
def test_notebook_runs(name, tmp_path):
    nb = jupytext.read(NOTEBOOKS / f"{name}.py")
    out = tmp_path / f"{name}.ipynb"
    papermill.execute_notebook(nb, str(out), parameters=SMOKE[name], kernel_name="python3", language="python",
                               cwd=str(NOTEBOOKS), progress_bar=False)
    executed = jupytext.read(out)
    assert any(c.get("outputs") for c in executed.cells if c.cell_type == "code")


def test_notebook_rejects_bad_parameter(tmp_path):
    nb = jupytext.read(NOTEBOOKS / "01_synthetic_world.py")
    with pytest.raises(papermill.PapermillExecutionError, match="N_STATS"):
        papermill.execute_notebook(nb, str(tmp_path / "bad.ipynb"), parameters={"N_STATS": "many"},
                                   kernel_name="python3", language="python", progress_bar=False)


def test_every_notebook_has_a_smoke_run():
    assert {p.stem for p in NOTEBOOKS.glob("*.py")} == set(SMOKE)
