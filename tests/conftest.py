"""Shared fixtures: the paper's arm, its task and its redundancy map."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))

import jdt_pin  # noqa: E402
from jdt_pin.paper import paper_task  # noqa: E402
from jdt_pin.redundancy import RedundancyMap  # noqa: E402

PLANAR3_URDF = ROOT / "robots" / "planar3" / "planar3.urdf"
LENGTHS = (1.0, 0.8, 0.5)
MASSES = (10.0, 8.0, 5.0)


@pytest.fixture(scope="session")
def planar3():
    return jdt_pin.load_robot(PLANAR3_URDF, "tool", gravity=False)


@pytest.fixture(scope="session")
def paper(planar3):
    """(task, redundancy map, initial configuration) of the paper's problem."""
    task, q0 = paper_task(planar3)
    return task, RedundancyMap(task, ["joint3"]), q0


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)
