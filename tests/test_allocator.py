"""keep_freed_memory: a freed block comes back without page faults (the kernel's count of this
process's minor faults is the oracle), in a fresh process each way, as the setting is per process.
Without it glibc maps the block afresh the second time too (then raises its threshold: from the
third time on it keeps such blocks itself, which is why a long run's pattern of sizes still faults)."""
import json
import subprocess
import sys

import pytest

from uniuncer_mini.allocator import keep_freed_memory

CHILD = """
import json, resource, sys
import numpy as np
from uniuncer_mini.allocator import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "keep" else None
faults = []
for _ in range(2):  # a 20 MB array written, freed, and made again
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.ones(5 << 20, np.float32)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    del a
print(json.dumps({"kept": kept, "faults": faults}))
"""


def _child(kind: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, kind], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_a_freed_block_comes_back_without_page_faults():
    default, keep = _child("default"), _child("keep")
    assert keep["kept"] is True
    first, again = default["faults"]
    assert first > 0 and again > first / 2              # glibc's default: the pages are new again
    first, again = keep["faults"]
    assert first > 0 and again < first / 10             # kept: the same pages, already there


def test_is_idempotent():
    assert keep_freed_memory() == keep_freed_memory()
