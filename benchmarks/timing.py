"""What the benchmarks and the timing probes share: functions timed side by side in one process."""
import time

import numpy as np


def interleaved(fns: dict, repeats: int) -> dict:
    """{name: median seconds of fn()}: one warm-up call each, then the functions in turn, so a
    drift of the machine's load falls on all alike."""
    seconds = {name: [] for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            seconds[name].append(time.perf_counter() - t0)
    return {name: float(np.median(s)) for name, s in seconds.items()}


def module_at(rev: str, module: str):
    """uniuncer_mini's `module` (e.g. "world.dataset") as commit `rev` had it, imported beside
    today's as uniuncer_at_REV.module (the package's imports within itself are relative): for
    timing a change against the code before it in one process. The package is taken with `git
    archive` into a temporary folder put on sys.path, once per rev."""
    import importlib
    import io
    import re
    import subprocess
    import sys
    import tarfile
    import tempfile
    from pathlib import Path

    name = "uniuncer_at_" + re.sub(r"\W", "_", rev)
    if name not in sys.modules:
        root = Path(__file__).resolve().parents[1]
        tar = subprocess.run(["git", "-C", str(root), "archive", rev, "uniuncer_mini"], check=True, capture_output=True).stdout
        folder = Path(tempfile.mkdtemp(prefix="module_at_"))
        tarfile.open(fileobj=io.BytesIO(tar)).extractall(folder, filter="data")
        (folder / "uniuncer_mini").rename(folder / name)
        sys.path.insert(0, str(folder))
    return importlib.import_module(f"{name}.{module}")
