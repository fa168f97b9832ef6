import os

if os.environ.get("PYTEST_XDIST_WORKER"):  # one torch thread per test process (and the kernels it starts): no oversubscription
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"

import fcntl
import shutil
from pathlib import Path

import numpy as np
import pytest

from uniuncer_mini.files import write_json
from uniuncer_mini.world.config import WorldConfig
from uniuncer_mini.world.dataset import generate, load, save


def pytest_collection_modifyitems(items):
    """Tests marked slow (sweeps, the cluster, notebooks: 10-80 s each) start first, so that the
    processes of pytest-xdist finish together instead of one waiting on a late long test."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: the rest keep their order


def _generated_once(tmp_path_factory, name: str, make) -> dict:
    """make() for this test session, made by the first of pytest-xdist's processes to ask and read
    from a file by the others (the folder above each process's own is the session's)."""
    root = _session_root(tmp_path_factory)
    path = root / f"{name}.npz"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            save(make(), path, {}, compress=False)
        return load(path)[0]


@pytest.fixture(scope="session")
def world500(tmp_path_factory):
    """500 stage1 scenes with the default knobs, shared by the world tests."""
    return _generated_once(tmp_path_factory, "world500", lambda: generate(WorldConfig(), 500, seed=123, progress=False))


@pytest.fixture(scope="session")
def hard200(tmp_path_factory):
    return _generated_once(tmp_path_factory, "hard200",
                           lambda: generate(WorldConfig(), 200, seed=7, split="stage2", progress=False))


def _session_root(tmp_path_factory) -> Path:
    """The folder every pytest-xdist process of this session shares (the one above its own)."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


@pytest.fixture(scope="session")
def smoke_world(tmp_path_factory) -> Path:
    """A world cache holding the smoke preset's scenes (default knobs, data seed 0), made once per
    test session: most tests that run an experiment use exactly these, and making them costs
    seconds each time."""
    from uniuncer_mini.experiment.run import datasets
    from uniuncer_mini.experiment.runconfig import RunConfig
    folder = _session_root(tmp_path_factory) / "smoke_world"
    with open(folder.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (folder / "complete").exists():
            with pytest.MonkeyPatch.context() as patch:
                patch.setenv("UNIUNCER_CACHE", str(folder))
                datasets(RunConfig(preset="smoke"), progress=False)
            (folder / "complete").touch()
    return folder


def copy_smoke_world(smoke_world: Path, cache: Path) -> Path:
    """cache, holding a copy of the smoke preset's scenes (a copy: a test may damage its own)."""
    cache.mkdir(parents=True, exist_ok=True)
    for path in smoke_world.glob("*.npz"):
        shutil.copyfile(path, cache / path.name)
    return cache


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch, smoke_world):
    """Each test its own world cache (beside tmp_path, which stays empty), starting with the smoke
    preset's scenes."""
    monkeypatch.setenv("UNIUNCER_CACHE", str(copy_smoke_world(smoke_world, tmp_path_factory.mktemp("cache"))))
    np.seterr(all="warn")


ROWS = [{"name": "baseline", "label": "Baseline", "config": {}, "paper_row": "SparseDrive", "context": False},
        {"name": "d_uncer", "label": "+D-Uncer", "config": {"d_uncer": True}, "paper_row": "+D-Uncer", "context": False}]


def make_sweep(folder, l2_by_row, scenes=50, col_step=None, rows=ROWS, hard=None):
    """A sweep whose runs have per-step L2 constant over steps and scenes (so l2_* = the value) and
    no collisions unless col_step = {row: step index that collides in every scene}; with hard = {row:
    factor}, the runs were also scored on a hard split whose L2 is factor x the value (no collisions)."""
    write_json(folder / "sweep.json", {"preset": "smoke", "seeds": [0, 1],
                                       "grid": {"name": "t", "title": "T", "paper": "tab4_nuscenes_ablation.csv",
                                                "rows": rows}})
    for row, values in l2_by_row.items():
        for seed, value in enumerate(values):
            run = folder / "runs" / f"{row}__seed{seed}"
            run.mkdir(parents=True, exist_ok=True)
            collision = np.zeros((scenes, 6), bool)
            if col_step and row in col_step:
                collision[:, col_step[row]] = True
            arrays = dict(l2=np.full((scenes, 6), value), collision=collision, expert_collision=np.zeros((scenes, 6), bool))
            col = 100 * collision.mean(0)
            metrics = {f"l2_{h}": value for h in ("1s", "2s", "3s", "avg")}
            metrics.update({f"l2_{h}_step": value for h in ("1s", "2s", "3s", "avg")})
            metrics.update({f"col_{h}{s}": 0.0 for h in ("1s", "2s", "3s", "avg") for s in ("", "_step")})
            metrics.update(col_avg=float(np.mean([col[:h].mean() for h in (2, 4, 6)])), params_m=1.0, fps=100.0 + seed,
                           test_scenes=scenes)
            if hard is not None:
                factor = hard[row]
                arrays.update(hard_l2=np.full((scenes, 6), factor * value), hard_collision=np.zeros((scenes, 6), bool),
                              hard_expert_collision=np.zeros((scenes, 6), bool))
                metrics.update({f"hard_l2_{h}": factor * value for h in ("1s", "2s", "3s", "avg")},
                               **{f"hard_col_{h}": 0.0 for h in ("1s", "2s", "3s", "avg")}, hard_test_scenes=scenes)
            np.savez(run / "per_scene.npz", **arrays)
            write_json(run / "metrics.json", metrics)
