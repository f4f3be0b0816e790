import numpy as np

from planners.nlp import EQ, INEQ, SOS, SolverOptions, solve


class Quadratic:
    """min (x0-2)^2 + (x1-2)^2  s.t.  x0 + x1 = 1,  x0 <= ineq,  x1 <= bound."""

    kinds = np.array([SOS, SOS, EQ, INEQ])

    def __init__(self, ineq: float, bound: float) -> None:
        self.ineq = ineq
        self.bounds = (np.array([-np.inf, -np.inf]), np.array([np.inf, bound]))

    def evaluate(self, x):
        r = np.array([x[0] - 2, x[1] - 2, 10 * (x[0] + x[1] - 1), x[0] - self.ineq])
        J = np.array([[1.0, 0], [0, 1.0], [10.0, 10.0], [1.0, 0]])
        return r, J


def test_active_bound():
    ret = solve(Quadratic(ineq=0.9, bound=0.3), np.zeros(2))
    assert ret.feasible
    np.testing.assert_allclose(ret.x, [0.7, 0.3], atol=3e-4)


def test_active_inequality():
    ret = solve(Quadratic(ineq=0.2, bound=np.inf), np.zeros(2))
    assert ret.feasible
    np.testing.assert_allclose(ret.x, [0.2, 0.8], atol=3e-4)


def test_unconstrained_optimum_inside():
    ret = solve(Quadratic(ineq=0.9, bound=np.inf), np.zeros(2))
    assert ret.feasible
    np.testing.assert_allclose(ret.x, [0.5, 0.5], atol=3e-4)


class Infeasible:
    kinds = np.array([EQ, EQ])
    bounds = None

    def evaluate(self, x):
        return np.array([x[0] - 1, x[0] + 1]), np.array([[1.0], [1.0]])


def test_infeasible_returns_not_feasible():
    ret = solve(Infeasible(), np.zeros(1), SolverOptions(stop_evals=50))
    assert not ret.feasible and ret.eq > 1.9 and ret.evals <= 50
