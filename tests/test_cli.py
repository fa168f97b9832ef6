"""Every entry point answers bad input with one line naming what is wrong and exit code 2, before
any work, and leaves existing files untouched."""
import json
import zipfile

import numpy as np
import pytest

from ablations import __main__ as ablations_cli
from uniuncer_mini.experiment import run
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world import dataset as world


@pytest.fixture
def files(tmp_path):
    existing = tmp_path / "existing.txt"
    existing.write_text("keep me")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    not_object = tmp_path / "list.json"
    not_object.write_text("[1, 2]")
    bad_world = tmp_path / "world.json"
    bad_world.write_text(json.dumps({"noise_mult": -1}))
    no_checkpoint = tmp_path / "sweep" / "runs" / "baseline__seed0"     # a finished run whose best.pt is gone
    no_checkpoint.mkdir(parents=True)
    (tmp_path / "sweep" / "sweep.json").write_text("{}")
    (no_checkpoint / "config.json").write_text(json.dumps({"planner": "sparsedrive"}))
    (no_checkpoint / "metrics.json").write_text(json.dumps({"l2_avg": 1.0}))
    return {"tmp": tmp_path, "existing": existing, "binary": binary, "list": not_object, "bad_world": bad_world,
            "sweep": tmp_path / "sweep"}


def _cases(f):
    t = f["tmp"]
    return [
        (run.main, ["--preset", "smoke", "--out", str(f["existing"])], "exists and is not a folder"),
        (run.main, ["--preset", "smoke", "--seed", "-1"], "RunConfig.seed"),
        (run.main, ["--config", str(t / "missing.json")], "--config"),
        (run.main, ["--config", str(f["binary"])], "--config"),
        (run.main, ["--config", str(f["list"])], "JSON object"),
        (run.main, ["--perception", "sensor", "--planner", "ego_mlp"], "RunConfig.perception"),
        (run.main, ["--planner-epochs", "-1"], "planner_epochs"),
        (world.main, ["--scenes", "0", "--out", str(t / "a.npz")], "--scenes"),
        (world.main, ["--scenes", "2", "--out", str(t / "no_folder" / "a.npz")], "its folder does not exist"),
        (world.main, ["--scenes", "2", "--out", str(t / "a.npz"), "--plot", str(t / "a.txt")], "--plot"),
        (world.main, ["--scenes", "2", "--out", str(t / "a.npz"), "--config", str(f["binary"])], "--config"),
        (world.main, ["--scenes", "2", "--out", str(t / "a.npz"), "--config", str(f["bad_world"])], "noise_mult"),
        (ablations_cli.main, ["run", "main", "--preset", "smoke", "--out", str(f["existing"])], "not a folder"),
        (ablations_cli.main, ["run", str(f["binary"])], "grid"),
        (ablations_cli.main, ["tables", str(f["existing"])], "not a sweep folder"),
        (ablations_cli.main, ["tables", str(t / "missing")], "not a sweep folder"),
        (ablations_cli.main, ["compare", str(t / "missing"), "paper"], "not a sweep folder"),
        (ablations_cli.main, ["hard-split", str(t / "missing")], "not a sweep folder"),
        (ablations_cli.main, ["hard-split", str(f["sweep"])], "no best.pt"),
    ]


def test_bad_input_gives_one_line_and_exit_2(files, capsys):
    for main, argv, message in _cases(files):
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_.value.code == 2, (argv, err)
        assert message in err[-1], (argv, err[-1])
        assert not any("Traceback" in line for line in err), argv
    assert files["existing"].read_text() == "keep me"
    assert not list(files["tmp"].glob("*.npz"))


def test_an_unreadable_world_cache_entry_is_regenerated_saying_so(capsys):
    cfg = WorldConfig()
    first = world.dataset(cfg, 3, 0, progress=False)
    path, = world.cache_dir().glob(f"*_{cfg.cache_key(0, 'stage1', 3)}.npz")
    path.write_bytes(path.read_bytes()[:200])                # truncated: a zipfile.BadZipFile
    with pytest.raises(zipfile.BadZipFile):
        world.load(path)
    again = world.dataset(cfg, 3, 0, progress=False)
    assert capsys.readouterr().err.count("regenerating") == 1
    for name, array in first.items():
        np.testing.assert_array_equal(again[name], array)
    world.load(path)                                          # the new entry is whole
