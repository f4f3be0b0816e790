"""The seed tutorial's cells: the integrated ones executed in physics through SimBot (CI-sized), and
a push motion the solver's stall rule must not cut short."""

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


def test_a_slowly_converging_push_motion_is_not_taken_for_a_stall():
    """The push cell's motion to the push start for this target converges only after ~80
    evaluations, six outer iterations at the penalty cap, two of them of one evaluation that
    lower the violation by under 2 %: the stall rule (SolverOptions.stop_stall) leaves it alone,
    the same solve as without the rule."""
    from planners.optim.nlp import SolverOptions

    C = tutorial.integrated_config()
    C.del_frame("obstacle")
    C.get_frame("l_panda_finger_joint1").set_joint_state(np.array([0.0]))
    M, _ = tutorial.push_waypoints(C, tutorial.BOX, np.array([0.12075, 0.46941, -0.09355]), "push")
    M.solve()
    assert M.feasible
    runs = []
    for stall in (0, SolverOptions().stop_stall):
        M1 = tutorial.push_approach_motion(M, tutorial.BOX)
        M1.options = SolverOptions(stop_stall=stall)
        M1.solve()
        runs.append((M1.feasible, M1.ret.evals))
    assert runs[0] == runs[1] and runs[0][0] and runs[0][1] > 60


# the feasible counts of `python scripts/tutorial.py` (seed 0), held a little below today's
# (6, 30, 10, 9, 20, 20, 7, 7, 7, 3, 3, 3, 22, 19 + 2 without the retract, 21): a cell that falls fails
FLOORS = {"grasp_top_box": 6, "grasp_box": 28, "grasp_cylinder": 9, "pick_and_place_waypoints": 8,
          "p2p: grasp IK": 19, "point_to_point_motion": 19, "obstacle pnp: waypoints": 6,
          "obstacle pnp: motion to grasp": 6, "obstacle pnp: motion to place": 6, "endless pnp: waypoints": 2,
          "endless pnp: motion to grasp": 2, "endless pnp: motion to place": 2, "push: waypoints": 19,
          "push: pushing motion": 19}


def test_every_tutorial_cell_keeps_its_feasible_counts():
    """Every cell of the tutorial runs, and none falls below its floor; the push cell reaches its
    push start (with or without the seed's retract) in at least 19 tries and completes at least 19
    pushes (rai 0.4.2 on the seed's cell, from its own earlier cells' states: 4)."""
    random.seed(0)
    np.random.seed(0)
    cells = {c.name: c for c in tutorial.run(None)}
    assert set(FLOORS) <= set(cells), sorted(cells)
    low = {name: cells[name].line() for name, floor in FLOORS.items() if cells[name].feasible < floor}
    assert not low, low
    reached = cells["push: motion to push start"].feasible + cells["push: ... without the retract"].feasible
    assert reached >= 19, (cells["push: motion to push start"].line(), cells["push: ... without the retract"].line())


def test_every_executed_placement_lands_within_2_cm():
    """The integrated pick-and-place cells in physics (the seed's problems; the carry keeps 3 cm
    from the table and the obstacle, and the box is set down from its re-perceived pose between the
    fingers): every executed placement rests within 2 cm of its planned pose."""
    random.seed(0)
    np.random.seed(0)
    for run, iterations, floor in ((tutorial.run_physics_obstacle, 7, 7), (tutorial.run_physics, 20, 5)):
        cell = run(iterations)
        assert cell.total >= floor and cell.feasible == cell.total, cell.line()
