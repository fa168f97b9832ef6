"""The sweep runner: notebook 03 executed with papermill once per (grid row, seed), in parallel,
resumable, one lock per output folder.

    results/NAME/sweep.json                     grid, preset, seeds of the sweep
    results/NAME/runs/<row>__seed<k>/           config.json, metrics.json, notebook.ipynb, log.csv, ...
    results/NAME/tables/                        compiled at the end (uniuncer_mini.evaluation.tables)

A run is complete when its metrics.json (written atomically, last) is readable, its config.json
equals the config this sweep would give it (fields added to RunConfig since it ran taking their
defaults, which keep what older code did; its folder may have moved, so a run copied from another
sweep counts) and the schedule metrics.json records is its preset's now; complete runs are
skipped, the others (failed, interrupted, made with other arguments or an older preset) are run
again.
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from uniuncer_mini.evaluation.metrics import HARD_PREFIX
from uniuncer_mini.experiment.run import resume_tag, score_hard_split
from uniuncer_mini.experiment.train import resume_state
from uniuncer_mini.experiment.runconfig import LEARNED_PLANNERS, RunConfig
from uniuncer_mini.files import write_json
from uniuncer_mini.world.config import DATASET_FORMAT, ConfigError

from . import cluster
from .grid import Grid

NOTEBOOK = Path(__file__).resolve().parent.parent / "notebooks" / "03_train_and_evaluate.py"
NOTEBOOK_FLAGS = {"s_uncer": "S_UNCER", "d_uncer": "D_UNCER", "uncer_gate": "UNCER_GATE", "gate_target": "GATE_TARGET"}
REQUIRED_METRICS = {"open_loop": ("l2_avg", "col_avg", "l2_avg_step", "col_avg_step", "test_scenes"),
                    "navhard": ("epdms", "epdms_stage1", "epdms_stage2", "test_scenes")}


class SweepLocked(RuntimeError):
    """Another runner works on this output folder."""


@dataclass(frozen=True)
class Run:
    run_id: str
    row: str
    seed: int
    config: RunConfig

    @property
    def folder(self) -> Path:
        return Path(self.config.out)

    def parameters(self) -> dict:
        """Typed papermill parameters of notebook 03 that rebuild exactly self.config."""
        values = self.config.to_dict()
        params = {NOTEBOOK_FLAGS[k]: values.pop(k) for k in NOTEBOOK_FLAGS}
        params.update(SEED=values.pop("seed"), PRESET=values.pop("preset"), OUT=values.pop("out"),
                      PROGRESS=False, SHOW_SCENES=2)
        defaults = RunConfig().to_dict()
        params["OPTIONS"] = {k: v for k, v in values.items() if v != defaults[k]}
        return params


def plan_runs(grid: Grid, preset: str, seeds: list[int], out: Path, threads: int = 1) -> list[Run]:
    """Every (row, seed) of the sweep, validated (RunConfig) before anything is written."""
    runs = []
    for row in grid.rows:
        for seed in seeds:
            run_id = f"{row.name}__seed{seed}"
            cfg = RunConfig.from_dict({**row.config, "seed": seed, "preset": preset, "threads": threads,
                                       "out": str((out / "runs" / run_id).resolve())})
            runs.append(Run(run_id, row.name, seed, cfg))
    return runs


def is_complete(run: Run) -> bool:
    try:
        metrics = json.loads((run.folder / "metrics.json").read_text())
        config = json.loads((run.folder / "config.json").read_text())
    except (OSError, ValueError):
        return False
    expected = run.config.to_dict()
    # fields this runner's RunConfig lacks were written by newer code (the checkout changed while a
    # sweep ran): the runner asked for nothing there, so they cannot make a finished run stale
    config = {k: v for k, v in {**RunConfig().to_dict(), **config, "out": expected["out"]}.items() if k in expected}
    # the schedule and the world's format too: a preset or a generator changed since makes the run stale
    return (config == expected and metrics.get("schedule") == run.config.schedule
            and metrics.get("dataset_format") == DATASET_FORMAT
            and all(k in metrics for k in REQUIRED_METRICS[run.config.benchmark]))


@contextmanager
def sweep_lock(out: Path):
    """Exclusive lock on out/.lock for as long as this runner (or a worker it forked) lives."""
    out.mkdir(parents=True, exist_ok=True)
    handle = open(out / ".lock", "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        handle.close()
        raise SweepLocked(f"another runner is working on {out} ({holder}); wait for it to finish or stop it") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}")
    handle.flush()
    try:
        yield
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


KERNEL = "uniuncer-mini-sweep"


def _kernel_folder(out: Path) -> Path:
    """One kernelspec folder per machine: cluster workers share the sweep folder, not the interpreter's path."""
    return out.resolve() / ".kernel" / socket.gethostname()


def sweep_kernel(folder: Path) -> str:
    """Name of a kernelspec for the interpreter that runs the sweep, put first on JUPYTER_PATH, so
    the notebooks run here whatever "python3" kernelspec comes earlier on the user's path."""
    spec = folder / "kernels" / KERNEL
    content = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
               "display_name": f"uniuncer-mini sweep ({sys.executable})", "language": "python"}
    try:
        current = json.loads((spec / "kernel.json").read_text())
    except (OSError, ValueError):
        current = None
    if current != content:  # written once (by the runner, before its workers start), not by each worker
        spec.mkdir(parents=True, exist_ok=True)
        write_json(spec / "kernel.json", content)
    path = [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep) if p and p != str(folder)]
    os.environ["JUPYTER_PATH"] = os.pathsep.join([str(folder), *path])
    return KERNEL


def execute(run: Run) -> dict:
    """Execute notebook 03 for one run (in a worker process); never raises."""
    import papermill

    t0 = time.perf_counter()
    run.folder.mkdir(parents=True, exist_ok=True)
    kernel = sweep_kernel(_kernel_folder(run.folder.parent.parent))
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"  # one thread per kernel; the kernel inherits it
    notebook = run.folder / "notebook.ipynb"
    result = {"run_id": run.run_id, "notebook": str(notebook), "ok": False, "error": None}
    saved_stderr = os.dup(2)
    try:
        # the kernel inherits this worker's stderr: its log lines go to the run folder, not the terminal
        with open(run.folder / "kernel.log", "w") as log:
            os.dup2(log.fileno(), 2)
        _execute_notebook(run, notebook, kernel)
        result["ok"] = is_complete(run)
        if not result["ok"]:
            result["error"] = "the notebook finished but metrics.json is missing or does not match the config"
    except papermill.PapermillExecutionError as err:
        result["error"] = f"{err.ename}: {err.evalue}".strip()
    except Exception as err:  # a dead kernel, a missing kernel, ...: reported, the sweep goes on
        result["error"] = f"{type(err).__name__}: {err}".splitlines()[0]
    finally:
        os.dup2(saved_stderr, 2)
        os.close(saved_stderr)
    if not result["ok"]:  # a run is complete only when its notebook finished: a resume runs it again
        (run.folder / "metrics.json").unlink(missing_ok=True)
    result["seconds"] = time.perf_counter() - t0
    return result


KERNEL_STARTS = 3  # kernels started at the same moment can race for a port ("Address already in use")


def _execute_notebook(run: Run, notebook: Path, kernel: str):
    """papermill on notebook 03 for the run; a kernel that dies before it answers (the port race)
    is started again, up to KERNEL_STARTS times."""
    import jupytext
    import papermill
    for attempt in range(1, KERNEL_STARTS + 1):
        try:
            return papermill.execute_notebook(jupytext.read(NOTEBOOK), str(notebook), parameters=run.parameters(),
                                              kernel_name=kernel, language="python", cwd=str(NOTEBOOK.parent),
                                              progress_bar=False)
        except RuntimeError as err:
            if "Kernel died before replying to kernel_info" not in str(err) or attempt == KERNEL_STARTS:
                raise
            print(f"{run.run_id}: the kernel died while starting ({err}); starting it again", file=sys.stderr)
            time.sleep(attempt)


def _summary_line(run: Run, result: dict) -> str:
    if not result["ok"]:
        return f"FAILED {run.run_id} after {result['seconds']:.0f} s: {result['error']}"
    m = json.loads((run.folder / "metrics.json").read_text())
    if "epdms" in m:
        return (f"done   {run.run_id} in {result['seconds']:.0f} s: EPDMS {m['epdms']:.1f} "
                f"(stage 1 {m['epdms_stage1']:.1f}, stage 2 {m['epdms_stage2']:.1f})")
    return f"done   {run.run_id} in {result['seconds']:.0f} s: L2 avg {m['l2_avg']:.3f} m, col avg {m['col_avg']:.2f} %"


def prepare_worlds(runs: list[Run]):
    """Generate (or find in the cache) every dataset the runs need, once, before the workers start."""
    from uniuncer_mini.experiment.run import datasets
    seen = set()
    for run in runs:
        key = (json.dumps(run.config.world, sort_keys=True), run.config.benchmark, run.config.preset,
               run.config.data_seed, tuple(run.config.resolved(f"{p}_scenes") for p in ("train", "planner", "val", "test")))
        if key not in seen:
            seen.add(key)
            datasets(run.config, progress=True)


def run_sweep(grid: Grid, runs: list[Run], out: Path, workers: int, sweep_info: dict, client=None) -> list[dict]:
    """Run what is not complete, on `workers` local processes or, with a distributed.Client, on its
    Dask cluster (ablations.cluster); returns the failures (run id, error line, notebook path)."""
    with sweep_lock(out):
        write_json(out / "sweep.json", {**sweep_info, "grid": grid.to_dict()})
        todo = [r for r in runs if not is_complete(r)]
        # seed by seed, so an interrupted sweep has whole tables for its first seeds; within a seed
        # the learned rows (the longest) first, so the cheap ones fill the gaps
        todo.sort(key=lambda r: (r.seed, not (r.config.planner in LEARNED_PLANNERS and r.config.perception == "learned")))
        skipped = len(runs) - len(todo)
        where = f"on {workers} worker{'s' if workers > 1 else ''}" if client is None else \
            f"on the Dask cluster at {client.scheduler.address} ({cluster.worker_count(client)} workers)"
        resuming = sum(resume_state(r.folder, resume_tag(r.config), mmap=True) is not None for r in todo)
        taken_up = f" ({resuming} taking up an interrupted training)" if resuming else ""
        print(f"{grid.name}: {len(runs)} runs, {skipped} complete already, {len(todo)} to run{taken_up} {where}")
        failures = []
        if todo:
            prepare_worlds(todo)
            sweep_kernel(_kernel_folder(out))
            bar = tqdm(total=len(todo), desc="runs", unit="run")
            finished = _local_results(todo, workers) if client is None else cluster.results(client, todo, execute)
            for run, result in finished:
                bar.write(_summary_line(run, result))
                bar.update()
                if not result["ok"]:
                    failures.append(result)
            bar.close()
    return failures


def _local_results(todo: list[Run], workers: int):
    with ProcessPoolExecutor(workers) as pool:
        futures = {pool.submit(execute, run): run for run in todo}
        for future in as_completed(futures):
            yield futures[future], future.result()


def runs_without_hard_split(out: Path) -> list[Path]:
    """Finished run folders of a sweep that were not scored on the hard split; ConfigError naming
    the first that cannot be (no checkpoint: checkpoints are not committed, rerun it)."""
    todo = []
    for folder in sorted((out / "runs").glob("*__seed*")):
        try:
            metrics = json.loads((folder / "metrics.json").read_text())
            planner = json.loads((folder / "config.json").read_text()).get("planner")
        except (OSError, ValueError):
            continue  # not finished: `run` redoes it, and then scores it on the hard split
        if HARD_PREFIX + "l2_avg" in metrics or "epdms" in metrics:   # the two-stage benchmark has no hard split
            continue
        if planner != "constant_velocity" and not (folder / "best.pt").exists():
            raise ConfigError(f"{folder}: no best.pt to score on the hard split (checkpoints are not committed); "
                              "rerun the sweep to make it")
        todo.append(folder)
    return todo


def score_hard_splits(out: Path, folders: list[Path]):
    """Score the run folders on the hard split, one after the other, under the sweep's lock."""
    with sweep_lock(out):
        for folder in tqdm(folders, desc="hard split", unit="run"):
            score_hard_split(folder)
