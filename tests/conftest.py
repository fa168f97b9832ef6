import numpy as np
import pytest

from uniuncer_mini.config import WorldConfig
from uniuncer_mini.world import generate


@pytest.fixture(scope="session")
def world500():
    """500 stage1 scenes with the default knobs, shared by the world tests."""
    return generate(WorldConfig(), 500, seed=123, progress=False)


@pytest.fixture(scope="session")
def hard200():
    return generate(WorldConfig(), 200, seed=7, split="stage2", progress=False)


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("UNIUNCER_CACHE", str(tmp_path / "cache"))
    np.seterr(all="warn")
