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
