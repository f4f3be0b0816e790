"""The seed tutorial's integrated cells executed in physics through SimBot (CI-sized)."""

import random
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import tutorial  # noqa: E402


@pytest.mark.parametrize("cell, iterations", [("obstacle", 3), ("endless", 4), ("push", 3)])
def test_integrated_cell_runs_in_physics(cell, iterations):
    random.seed(0)
    np.random.seed(0)
    run = {"obstacle": tutorial.run_physics_obstacle, "endless": tutorial.run_physics,
           "push": tutorial.run_physics_push}[cell]
    result = run(iterations)
    assert result.tries == iterations
    assert result.total >= 1  # at least one plan was executed in physics
    assert result.feasible >= 1, result.line()  # and put the box where it was planned to go
