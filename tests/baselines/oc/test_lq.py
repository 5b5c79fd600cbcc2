"""Without constraints, the solver path reproduces the finite-horizon discrete Riccati optimum."""

from __future__ import annotations

import numpy as np

from pgbaselines.baselines.oc.config import OCConfig
from pgbaselines.baselines.oc.models import SystemModel
from pgbaselines.baselines.oc.problem import ProblemSpec
from pgbaselines.baselines.oc.solve import OCSolver


def _double_integrator(ops, x, u, p):
    return [x[2], x[3], u[0], u[1]]


def test_lq_cost_matches_riccati():
    model = SystemModel("double_integrator", ("car",), ("x", "y", "v_x", "v_y"), ("a_x", "a_y"),
                        ((-np.inf, np.inf),) * 2, ("x", "y"), _double_integrator)
    H, dt, gamma = 25, 0.1, 0.97
    Q, R = (1.0, 2.0), (0.3, 0.1)
    spec = ProblemSpec(model=model, position_in_state=(0, 1), horizon=H, dt=dt, gamma_step=gamma,
                       integrator="euler", Q=Q, R=R, goal_center=(0.0, 0.0))
    solver = OCSolver(spec, OCConfig(tol=1e-10, constr_viol_tol=1e-10))
    x0 = np.array([1.5, -0.7, 0.2, 0.4])
    sol = solver.solve(x0)
    assert sol.success

    # finite-horizon Riccati with time-varying state weight γ^{k+1} Q (paper objective), P_H = 0
    A = np.eye(4)
    A[0, 2] = A[1, 3] = dt
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = dt
    Qx = np.zeros((4, 4))
    Qx[:2, :2] = np.diag(Q)
    Rm = np.diag(R)
    P = np.zeros((4, 4))
    for k in range(H - 1, -1, -1):
        K = np.linalg.solve(Rm + B.T @ P @ B, B.T @ P @ A)
        P = gamma ** (k + 1) * Qx + A.T @ P @ A - A.T @ P @ B @ K
    assert abs(sol.cost - x0 @ P @ x0) < 1e-6 * max(1.0, x0 @ P @ x0)
    # the trajectory obeys the dynamics
    np.testing.assert_allclose(sol.states[1:], sol.states[:-1] @ A.T + sol.controls @ B.T, atol=1e-8)
