"""A sweep on a Dask cluster of a scheduler and two workers on 127.0.0.1, started and stopped
here: the runs finish as on the local pool, and a worker killed mid-run loses nothing."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_ablations import TWO_ROWS

from ablations import __main__ as cli

ROOT = Path(__file__).resolve().parent.parent
DASK = str(Path(sys.executable).parent / "dask")  # the `dask` command of this environment


def _start(args, env, log):
    return subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _wait_for(condition, seconds, what):
    deadline = time.time() + seconds
    while time.time() < deadline:
        if condition():
            return
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def dask_cluster(tmp_path):
    """(scheduler address, [worker processes], env): a scheduler and two one-thread workers
    without nannies (a killed worker stays dead), all on 127.0.0.1."""
    env = dict(os.environ)  # the test's own world cache (UNIUNCER_CACHE)
    log = open(tmp_path / "dask.log", "w")
    scheduler_file = tmp_path / "scheduler.json"
    procs = [_start([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--no-dashboard", "--scheduler-file", str(scheduler_file)], env, log)]
    try:
        _wait_for(scheduler_file.exists, 60, "the scheduler")
        address = json.loads(scheduler_file.read_text())["address"]
        workers = [_start([DASK, "worker", address, "--nthreads", "1", "--no-nanny",
                           "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}"], env, log) for i in range(2)]
        procs += workers
        from distributed import Client
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, dict(zip(("w0", "w1"), workers)), env
    finally:  # SIGKILL: on SIGTERM a worker waits for its task to finish (20 s and more)
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        log.close()


@pytest.mark.slow
def test_a_sweep_on_dask_survives_a_killed_worker(tmp_path, dask_cluster):
    address, workers, env = dask_cluster
    grid = tmp_path / "two_rows.toml"
    grid.write_text(TWO_ROWS)
    out = tmp_path / "sweep"
    runner = subprocess.Popen([sys.executable, "-m", "ablations", "run", str(grid), "--preset", "smoke", "--seeds", "0",
                               "--scheduler", address, "--out", str(out)], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # kill a worker while its run trains (its run folder has a config.json)
    from distributed import Client
    with Client(address, timeout=30) as client:
        names = {w: info["name"] for w, info in client.scheduler_info(n_workers=-1)["workers"].items()}

        def busy():
            return [(names[w], key) for w, keys in client.processing().items() for key in keys
                    if any((run / "config.json").exists() and run.name in key for run in out.glob("runs/*"))]
        _wait_for(busy, 240, "a run to start on a worker")
        name, key = busy()[0]
        os.killpg(workers[name].pid, signal.SIGKILL)
    log, _ = runner.communicate(timeout=400)
    assert runner.returncode == 0, log
    assert f"on the Dask cluster at {address} (2 workers)" in log
    metrics = sorted(out.glob("runs/*/metrics.json"))
    assert [p.parent.name for p in metrics] == ["baseline__seed0", "d_uncer__seed0"]
    assert all(json.loads(p.read_text())["l2_avg"] > 0 for p in metrics)
    assert (out / "tables" / "tab4.md").exists() and "+D-Uncer" in log
    assert "FAILED" not in log
    killed_run = next(p.parent.name for p in metrics if p.parent.name in key)   # it was redone on the other worker
    assert (out / "runs" / killed_run / "notebook.ipynb").exists()


def test_an_unreachable_scheduler_exits_2_before_anything_is_written(tmp_path, capsys):
    import dask
    out = tmp_path / "sweep"
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}), pytest.raises(SystemExit) as exit_:
        cli.main(["run", "nuscenes_ablation", "--preset", "smoke", "--scheduler", "tcp://127.0.0.1:1",
                  "--out", str(out)])
    assert exit_.value.code == 2
    assert "no Dask scheduler answered" in capsys.readouterr().err
    assert not out.exists()
