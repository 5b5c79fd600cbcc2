"""IPOPT (through casadi ``nlpsol``) for the problem of ``problem.py``: built once, solved many
times with the start x_0 as a parameter, optionally warm-started from the previous solution.

Decision vector (multiple shooting): w = [x_1 … x_H, u_0 … u_{H−1}, s], s the terminal-set slack
(only for the soft goal). Map and state bounds are variable bounds; dynamics defects, keep-out
and terminal set are the constraints g.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pgbaselines.baselines.oc.config import OCConfig, resolve_solver
from pgbaselines.baselines.oc.guess import GeodesicField, path_guess, reverse_guess, rollout_guess
from pgbaselines.baselines.oc.problem import ProblemSpec


@dataclass(frozen=True)
class Solution:
    """One solve: ``states`` x_0..x_H (H+1, n), ``controls`` (H, m), the objective value, IPOPT's
    return status, whether it converged, the wall time [s] and IPOPT's iteration count."""

    success: bool
    status: str
    states: np.ndarray
    controls: np.ndarray
    cost: float
    solve_time: float
    iterations: int
    w: np.ndarray  # raw decision vector (for warm starts)


class OCSolver:
    """The NLP of one ``ProblemSpec``; ``solve(x0)`` many times."""

    def __init__(self, spec: ProblemSpec, cfg: OCConfig | None = None) -> None:
        import casadi as ca

        cfg = resolve_solver(cfg or OCConfig(), spec.model.name)
        self.spec, self.cfg = spec, cfg
        model = spec.model
        n, m, H = model.n_states, model.n_controls, spec.horizon
        ix, iy = spec.position_in_state
        soft = spec.goal_radius is not None and spec.goal_mode == "soft"
        hard = spec.goal_radius is not None and spec.goal_mode == "hard"

        xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
        step = ca.Function("F", [xs, us], [model.step(xs, us, spec.dt, spec.integrator)])

        x0 = ca.SX.sym("x0", n)
        X = ca.SX.sym("X", n, H)  # x_1..x_H
        U = ca.SX.sym("U", m, H)
        S = ca.SX.sym("s", 1 if soft else 0)
        Q, R, W = np.diag(spec.Q), np.diag(spec.R), np.diag(spec.W)
        pstar = np.asarray(spec.goal_center, dtype=float)
        ptrap = np.asarray(spec.trap_center, dtype=float) if spec.trap_center is not None else None

        J = 0
        g, lbg, ubg = [], [], []
        prev = x0
        for k in range(H):
            pk = ca.vertcat(prev[ix], prev[iy])
            e = pk - pstar
            disc = spec.gamma_step ** (k + 1)
            J += disc * ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, k].T, R, U[:, k]])
            if ptrap is not None and np.any(W):
                et = pk - ptrap
                J -= disc * ca.mtimes([et.T, W, et])  # trap repulsion (paper, quadrotor)
            xk1 = X[:, k]
            g.append(xk1 - step(prev, U[:, k]))
            lbg += [0.0] * n
            ubg += [0.0] * n
            nc = spec.obstacle_checks
            for j in range(1, nc + 1):  # segment points before the knot, then the knot (j = nc)
                q = [prev[i] + (j / nc) * (xk1[i] - prev[i]) for i in (ix, iy)]
                for ob in spec.obstacles:
                    lev = sum(((qi - c) / a) ** ob.power for qi, c, a in zip(q, ob.center, ob.semi_axes, strict=True))
                    g.append((lev + 1e-9) ** (1.0 / ob.power))  # p-norm ≥ 1, scales like a distance
                    lbg.append(1.0)
                    ubg.append(np.inf)
            prev = xk1
        if soft or hard:
            eH = ca.vertcat(prev[ix], prev[iy]) - pstar
            d2 = ca.dot(eH, eH)
            g.append(d2 - S[0] if soft else d2)
            lbg.append(-np.inf)
            ubg.append(spec.goal_radius**2)
            if soft:
                J += spec.goal_weight * S[0]

        w = ca.vertcat(ca.vec(X), ca.vec(U), S)
        nlp = {"x": w, "p": x0, "f": J, "g": ca.vertcat(*g)}
        opts = {
            "print_time": False,
            "ipopt.print_level": cfg.print_level,
            "ipopt.sb": "yes",
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.tol": cfg.tol,
            "ipopt.constr_viol_tol": cfg.constr_viol_tol,
        }
        self._solver = ca.nlpsol("oc", "ipopt", nlp, opts)
        self._lbg, self._ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)

        # variable bounds: states (map + state bounds), controls, slack
        sb = list(spec.state_bounds or [(-np.inf, np.inf)] * n)
        if spec.position_bounds is not None:
            sb[ix], sb[iy] = spec.position_bounds
        lx = np.array([b[0] for b in sb] * H)
        ux = np.array([b[1] for b in sb] * H)
        cb = spec.control_bounds or [(-np.inf, np.inf)] * m
        lu, uu = np.array([b[0] for b in cb] * H), np.array([b[1] for b in cb] * H)
        self._lbx = np.concatenate([lx, lu, [0.0] * S.numel()])
        self._ubx = np.concatenate([ux, uu, [np.inf] * S.numel()])
        self._n, self._m, self._H, self._ns = n, m, H, S.numel()
        self._last: Solution | None = None
        self._field: GeodesicField | None = None

    # ------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous solution (the next solve is cold-started)."""
        self._last = None

    def initial_guess(self, x0: np.ndarray, variant: int = 0) -> np.ndarray:
        """Cold start (see ``guess``): the geodesic path to the goal, or the nominal rollout when
        configured or when the problem has no map/goal; clipped to the variable bounds."""
        spec = self.spec
        if self._field is None and self.cfg.initial_guess == "path" and spec.position_bounds is not None:
            self._field = GeodesicField(spec)
        guess = None
        if self._field is not None and variant < 2:
            guess = path_guess(spec, self._field, x0, flip=variant == 1)
        elif self._field is not None and variant == 3:
            guess = reverse_guess(spec, self._field, x0)  # None for models that cannot reverse
        xs, us = guess if guess is not None else rollout_guess(spec, x0)
        w = np.concatenate([xs.reshape(-1), us.reshape(-1), np.zeros(self._ns)])
        return np.clip(w, self._lbx, self._ubx)

    def variable_bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lbx, ubx) of a solve from ``x0``: the state bounds widened, at every knot, to contain the
        start's own components (a start faster than the bounds, ``ProblemSpec.start_bounds``, must
        be allowed to slow down; a start inside them solves exactly the nominal problem)."""
        lo, hi = self._lbx.copy(), self._ubx.copy()
        nx = self._n * self._H
        ix, iy = self.spec.position_in_state
        for i in range(self._n):
            if i in (ix, iy):
                continue
            lo[i:nx:self._n] = np.minimum(lo[i:nx:self._n], x0[i])
            hi[i:nx:self._n] = np.maximum(hi[i:nx:self._n], x0[i])
        return lo, hi

    @property
    def last(self) -> Solution | None:
        """The previous converged solution (the warm start), None after ``reset``."""
        return self._last

    def shifted_last(self, steps: int) -> np.ndarray | None:
        """The previous converged solution's decision vector moved ``steps`` OC steps on (its
        last knot and control repeated at the end): the warm start of a receding-horizon re-plan
        ``steps`` OC steps later (``closed_loop.py``). None after ``reset``."""
        if self._last is None:
            return None
        s = min(max(int(steps), 0), self._H)
        X, U = self._last.states[1:], self._last.controls
        X = np.concatenate([X[s:], np.repeat(X[-1:], s, axis=0)])
        U = np.concatenate([U[s:], np.repeat(U[-1:], s, axis=0)])
        return np.concatenate([X.reshape(-1), U.reshape(-1), self._last.w[self._n * self._H + self._m * self._H:]])

    def solve(self, x0: np.ndarray, guess: int | None = None, w0: np.ndarray | None = None) -> Solution:
        """Solve from start ``x0``. ``guess``: −1 = warm start from the previous converged
        solution, 0 = geodesic path, 1 = mirrored path (first turn the other way), 2 = nominal
        rollout, 3 = back up first, then the path (speed-controlled cars; else the rollout);
        None = warm if the config's ``warm_start`` and there is a previous solution. ``w0``, a
        decision vector (e.g. ``shifted_last``), is the initial guess instead when given."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if guess is None:
            guess = -1 if (self.cfg.warm_start and self._last is not None) else 0
        if w0 is not None:
            w0 = np.asarray(w0, dtype=float).reshape(-1)
        elif guess == -1 and self._last is not None:
            w0 = self._last.w
        else:
            w0 = self.initial_guess(x0, max(guess, 0))
        t0 = time.perf_counter()
        try:
            lbx, ubx = self.variable_bounds(x0)
            res = self._solver(x0=np.clip(w0, lbx, ubx), p=x0, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
            stats = self._solver.stats()
            status, success = str(stats.get("return_status", "?")), bool(stats.get("success", False))
            iters = int(stats.get("iter_count", -1))
            w = np.asarray(res["x"]).reshape(-1)
            cost = float(res["f"])
        except RuntimeError as err:  # casadi raises on evaluation errors (NaN in the model)
            status, success, iters, w, cost = f"error: {err}", False, -1, w0, float("nan")
        elapsed = time.perf_counter() - t0
        nx = self._n * self._H
        states = np.vstack([x0, w[:nx].reshape(self._H, self._n)])
        controls = w[nx : nx + self._m * self._H].reshape(self._H, self._m)
        sol = Solution(success, status, states, controls, cost, elapsed, iters, w)
        if success:
            self._last = sol
        return sol
