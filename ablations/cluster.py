"""Sweeps on a Dask distributed cluster: every (row, seed) is one task, `runner.execute` on a
worker, so a run there is exactly a run of the local pool (notebook 03 under papermill).

The user starts the cluster (`dask scheduler`, then `dask worker ADDRESS --nthreads 1` on every
machine, or dask-jobqueue's SLURMCluster); the workers must see the results folder and the world
cache (UNIUNCER_CACHE) at the same paths as the runner, which generates the worlds before it
submits anything. A worker that dies mid-run loses only that run: the scheduler gives its task to
another worker (up to `distributed.scheduler.allowed-failures` times), and the run starts again.
"""
from __future__ import annotations

import contextlib
from collections.abc import Iterator


class SchedulerUnreachable(RuntimeError):
    """No Dask scheduler answered at the address given."""


class WorkerSetupError(RuntimeError):
    """The cluster's workers cannot run sweep runs as they are started."""


@contextlib.contextmanager
def connect(address: str):
    """A distributed.Client on the scheduler at address, closed on exit; SchedulerUnreachable
    (naming the address) when none answers within Dask's connect timeout
    (`distributed.comm.timeouts.connect`, 30 s unless configured)."""
    from distributed import Client
    try:
        client = Client(address, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise SchedulerUnreachable(f"--scheduler {address}: no Dask scheduler answered ({type(err).__name__}: "
                                   f"{err}); start one with `dask scheduler` and its workers with `dask worker "
                                   f"{address}`") from None
    try:
        check_workers(client)
        yield client
    finally:
        client.close()


def worker_count(client) -> int:
    return len(client.scheduler_info(n_workers=-1)["workers"])


def check_workers(client):
    """WorkerSetupError where a worker has several threads: a run redirects its process's stderr
    into its run folder, so two runs must not share a worker process."""
    for info in client.scheduler_info(n_workers=-1)["workers"].values():
        if info["nthreads"] != 1:
            raise WorkerSetupError(f"Dask worker {info['name']} has {info['nthreads']} threads; start workers with "
                                   "`dask worker ADDRESS --nthreads 1 --nworkers N` (one run per process)")


def results(client, runs: list, execute) -> Iterator[tuple[object, dict]]:
    """(run, result of execute(run)) as the cluster finishes them; a task the cluster gave up on
    (its workers kept dying) comes back as a failed result, like a failed notebook."""
    from distributed import as_completed
    futures = {client.submit(execute, run, key=f"uniuncer-run-{run.run_id}-{id(runs)}", pure=False): run
               for run in runs}
    for future in as_completed(futures, loop=client.loop):
        run = futures[future]
        try:
            result = future.result()
        except Exception as err:  # KilledWorker, a lost scheduler, ...
            result = {"run_id": run.run_id, "notebook": str(run.folder / "notebook.ipynb"), "ok": False,
                      "error": f"{type(err).__name__}: {err}".splitlines()[0], "seconds": float("nan")}
        yield run, result
