"""Doomed states: where a crash is certain under the robot's limits, and what such a state is worth.

V_oc is fitted on goal-reaching MPC solutions, so it knows nothing of the states the optimal
controller never visits: a quadrotor 0.1 m under the ceiling climbing at 3 m/s, or about to turn
over. From such a state every control crashes; its value is the crash's discounted reward, and
V_oc returns exactly that there (``fit.ValueFunction``, ``FitConfig.doom_head``).

**The test certifies doom; it never claims escape.** It propagates an *over-approximation* of the
set of states the robot can reach (interval bounds per axis, a relaxation of its dynamics under
its input limits) on the env's time grid, for ``DOOM_HORIZON`` seconds. A state is *doomed* when
at some env step j the whole reachable box lies inside the crash set (past a wall's margin line,
inside one obstacle's collision zone, or — the quadrotor — the pitch interval beyond the turnover
angle) and no earlier box touches the goal or the trap (no trajectory ends there first). Since
the true reachable set lies inside the box, every trajectory has crashed by step j: the doomed
set found is a subset of the truly doomed one, a lower bound on doom (equivalently, the set of
states it does not flag is an upper bound on the escapable ones: "not doomed" means "not
certified", never "can escape"). A family of simulated brake/escape manoeuvres would give the
opposite bound (an escape found is real, a failure to find one proves nothing), which is why a
relaxation is used. At rest (the quadrotor level) the box contains the start position at every
step (every relaxed acceleration interval holds 0: the robot can hover or stay stopped), so a
rest state in free space is never flagged.
Both integrators of the envs (explicit Euler: the quadrotor; semi-implicit: the car) are covered:
a position step uses the wider of the two velocity bounds around it.

**The value of a doomed state** is V = Σ_{i<n} γ^i r_step + γ^n r_collision, γ = the labels'
discount per OC step (``ProblemSpec.gamma_step``, the label discount ``label_gamma`` taken to the
OC step ``dt``), n = ⌈t / dt_OC⌉ OC steps (the labels' knot at or after the crash,
``dataset.label_trajectory``), t = j · dt_env the latest impact the test allows. With r_collision
< 0 (and r_step = 0, as on every task here) the true value γ^{t_true} r_collision, t_true ≤ t, is
at most V: V is the best the robot can still get. The env's time limit is ignored, as the labels
ignore it.

Per robot type (``doom_test``):

- **quadrotor** (planar, x = (x, v_x, z, v_z, ψ, ω), thrust F_i ∈ [F_min, F_max] per rotor):
  the pitch rate obeys I ω̇ = l (F1 − F2) − C_ψ ω, so the largest angular deceleration by thrust
  is α_max = l (F_max − F_min) / I_yy (one rotor full, the other at minimum; QuadTrap-v1:
  0.3 · (11 − 5) / 0.125 = 14.4 rad/s²). Turning ω down to 0 at α_max, drag only helping, takes
  the angle Δψ = ω²/(2 α_max) without drag, and with it (k = C_ψ / I_yy)
  Δψ = |ω|/k − (α_max/k²) ln(1 + k|ω|/α_max) ≤ ω²/(2 α_max) (from ω̇ = −α_max − k ω integrated
  to ω = 0). So a state with sign(ω) ψ + Δψ(|ω|) > ψ_turnover turns over whatever the rotors do:
  the analytic turnover bound ``turnover_certain`` (the drag-free form |ψ| + ω²/(2 α_max) >
  ψ_turnover for ω toward the turnover, with drag a little weaker, so never a false doom). Its
  time is the crossing of ψ_turnover under full counter-torque. For collisions: ψ stays within
  the turnover angle (beyond it is a crash too), and the pitch interval from the rate bounds gives
  per step the ranges of sin ψ and cos ψ, hence of the thrust's accelerations (F1 + F2) sin ψ / m
  and (F1 + F2) cos ψ / m − g, with the linear drag exact.
- **car** (x, y, θ and, where the state has them, v, ω): speed interval from the start speed and
  ±a_max (``CarLimits.accel_max``), within the speed range; turn-rate interval ±α_max from the
  start rate (``turn_accel_max``), within ±ω_max and ±κ|v| (``turn_rate_per_speed``); the heading
  interval their sum; the velocity per axis is the product of the speed and cos/sin intervals (a
  steered car's slip angle, ≤ atan(tan δ_max / 2), widens the direction). Where the speed is not
  in the state: at an OC state of a constant-speed model (the 3D Dubins car) it is the model's
  speed and cannot change, and ω is its bounded control; otherwise (a speed that is a control)
  any speed of the range at once (HighwayNav-v1's kinematic car: never doomed at an OC state).
  CarNav-v1's V_oc is the Dubins car's, blind to speed, but on RL observations the test reads
  the env's speed and rate, so V_oc tells a car racing at a wall from one parked there
  (``doom_figures.py``'s speed-sensitivity figure). The crash set is the TaskSpec's reward rule:
  CarNav's own; for HighwayNav-v1 its disc-margin abstraction of highway-env's rectangles.
- **point mass** (PointMaze): no doomed states. The env has no crash: a wall contact is no
  outcome (``collision_reward = 0``, never terminal), so nothing is unavoidable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pgbaselines.baselines.oc.models import SystemModel
from pgbaselines.baselines.oc.problem import ProblemSpec
from pgbaselines.envs.task_spec import OUTCOME_NONE, CarLimits, TaskSpec

DOOM_HORIZON = 2.0  # [s] look-ahead of the test: beyond it the relaxed boxes are too wide to certify a crash


@dataclass(frozen=True)
class DoomTest:
    """The test of one task and model (``doom_test``): ``kind`` "quadrotor" or "car", the
    constants it reads, the env step [s] of its time grid, its horizon [env steps], and the
    labels' OC step [s] and discount per OC step for the value."""

    kind: str
    params: tuple[tuple[str, float], ...]
    env_dt: float
    steps: int
    oc_dt: float
    gamma_step: float

    def p(self, name: str) -> float:
        return dict(self.params)[name]

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "params": [[k, v] for k, v in self.params], "env_dt": self.env_dt,
                "steps": self.steps, "oc_dt": self.oc_dt, "gamma_step": self.gamma_step}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DoomTest:
        return cls(str(d["kind"]), tuple((str(k), float(v)) for k, v in d["params"]), float(d["env_dt"]),
                   int(d["steps"]), float(d["oc_dt"]), float(d["gamma_step"]))

    # ---- the test ------------------------------------------------------------------------------
    def check(self, task: TaskSpec, comps: Mapping[str, np.ndarray],
              oc_state: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(doomed (N,), impact step (N,) [env steps], −1 where not doomed) of states given by
        component (N,) arrays; ``oc_state``: they are OC states (a missing speed is the model's)."""
        c = {k: np.atleast_1d(np.asarray(v, dtype=np.float64)).reshape(-1) for k, v in comps.items()}
        pos = np.stack([c[n] for n in task.position_names], axis=-1)
        spin_out = None
        if self.kind == "quadrotor":
            lo, hi, spin_step, spin_out = self._quad_boxes(c, task.position_names)
        else:
            lo, hi = self._car_boxes(c, oc_state)
            spin_step = np.full(len(pos), -1)
        start = np.concatenate([pos[:, None, :], lo], axis=1), np.concatenate([pos[:, None, :], hi], axis=1)
        crash = boxes_in_crash_set(task, *start)
        crash[:, 0] = False  # a position in a terminal region is the terminal head's, not the test's
        if spin_out is not None:
            crash[:, 1:] |= spin_out  # the pitch interval beyond the turnover angle at that step
            crash[:, 0] |= np.abs(c["psi"]) > self.p("turnover")
        ends = np.maximum.accumulate(boxes_touch_end(task, *start), axis=1)  # goal/trap reachable by then
        ok = crash & ~ends
        doomed = ok.any(axis=1)
        step = np.where(doomed, np.argmax(ok, axis=1), -1)
        if self.kind == "quadrotor":  # the analytic turnover bound, where its time is inside the horizon
            use = (spin_step >= 0) & ~ends[np.arange(len(pos)), np.clip(spin_step, 0, self.steps)]
            step = np.where(use & ((step < 0) | (spin_step < step)), spin_step, step)
            doomed |= use
        free = task.classify(pos) == OUTCOME_NONE
        return doomed & free, np.where(doomed & free, step, -1)

    def value(self, task: TaskSpec, steps: np.ndarray) -> np.ndarray:
        """V = Σ_{i<n} γ^i r_step + γ^n r_collision, n = ⌈steps · dt_env / dt_OC⌉ (module doc)."""
        n = np.ceil(np.maximum(np.asarray(steps, dtype=np.float64), 0.0) * self.env_dt / self.oc_dt - 1e-9)
        g = self.gamma_step
        carry = n if g == 1.0 else (1.0 - g**n) / (1.0 - g)
        return task.step_reward * carry + g**n * task.collision_reward

    def crash_value(self, task: TaskSpec, comps: Mapping[str, np.ndarray],
                    oc_state: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(doomed (N,), V_doom (N,), nan where not doomed)."""
        doomed, steps = self.check(task, comps, oc_state)
        return doomed, np.where(doomed, self.value(task, steps), np.nan)

    # ---- quadrotor -----------------------------------------------------------------------------
    def _quad_boxes(self, c: Mapping[str, np.ndarray], names: tuple[str, str]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position boxes (N, K, 2) lo/hi, the analytic turnover step (−1: none) and where the
        pitch interval lies wholly beyond the turnover angle (N, K)."""
        m, g, cv, cp, iyy, arm = (self.p(k) for k in ("mass", "gravity", "drag_v", "drag_psi", "inertia_yy", "arm"))
        f_lo, f_hi, lim = 2.0 * self.p("thrust_min"), 2.0 * self.p("thrust_max"), self.p("turnover")
        alpha = arm * (self.p("thrust_max") - self.p("thrust_min")) / iyy  # [rad/s²] α_max
        dt, K = self.env_dt, self.steps
        psi, om = (_bounds(c[k]) for k in ("psi", "omega"))
        psi_b, _ = _propagate(psi, om, -alpha, alpha, cp / iyy, dt, K)  # (N, K+1) lo/hi
        spin_out = (psi_b[0][:, 1:] > lim) | (psi_b[1][:, 1:] < -lim)
        # pitch per step: the hull of the step's two ends, inside ±turnover (beyond it: crashed)
        p_lo = np.maximum(np.minimum(psi_b[0][:, :-1], psi_b[0][:, 1:]), -lim)
        p_hi = np.minimum(np.maximum(psi_b[1][:, :-1], psi_b[1][:, 1:]), lim)
        p_hi = np.maximum(p_hi, p_lo)
        s_lo, s_hi = np.sin(p_lo), np.sin(p_hi)  # sin is monotone on [−lim, lim] ⊂ (−π/2, π/2)
        c_lo = np.minimum(np.cos(p_lo), np.cos(p_hi))
        c_hi = np.where((p_lo <= 0.0) & (p_hi >= 0.0), 1.0, np.maximum(np.cos(p_lo), np.cos(p_hi)))
        ux = (np.where(s_lo < 0, f_hi * s_lo, f_lo * s_lo) / m, np.where(s_hi > 0, f_hi * s_hi, f_lo * s_hi) / m)
        uz = (f_lo * c_lo / m - g, f_hi * c_hi / m - g)
        box_x, _ = _propagate(_bounds(c[names[0]]), _bounds(c[f"v_{names[0]}"]), *ux, cv / m, dt, K)
        box_z, _ = _propagate(_bounds(c[names[1]]), _bounds(c[f"v_{names[1]}"]), *uz, cv / m, dt, K)
        lo = np.stack([box_x[0][:, 1:], box_z[0][:, 1:]], axis=-1)
        hi = np.stack([box_x[1][:, 1:], box_z[1][:, 1:]], axis=-1)
        t_cross = turnover_time(c["psi"], c["omega"], alpha, cp / iyy, lim)
        spin = np.where(np.isfinite(t_cross), np.ceil(t_cross / dt - 1e-9), -1).astype(int)
        return lo, hi, np.where(spin <= K, spin, -1), spin_out

    # ---- car -------------------------------------------------------------------------------------
    def _car_boxes(self, c: Mapping[str, np.ndarray], oc_state: bool) -> tuple[np.ndarray, np.ndarray]:
        dt, K = self.env_dt, self.steps
        n = len(c["x"])
        t = dt * np.arange(K + 1)[None, :]  # [s]
        v_min, v_max, a = self.p("v_min"), self.p("v_max"), self.p("accel_max")
        w_max, kappa, al, slip = self.p("omega_max"), self.p("kappa"), self.p("turn_accel_max"), self.p("slip")
        model_v = self.p("model_speed")
        if "v" in c:
            v0 = c["v"][:, None]
            s_lo, s_hi = np.maximum(v0 - _times(a, t), v_min), np.minimum(v0 + _times(a, t), v_max)
        elif oc_state and math.isfinite(model_v):  # a constant-speed model's own state
            s_lo = s_hi = np.full((n, K + 1), model_v)
        else:  # the speed is a control: any speed of the range at once
            s_lo, s_hi = np.full((n, K + 1), v_min), np.full((n, K + 1), v_max)
        s_abs = np.maximum(np.abs(s_lo), np.abs(s_hi))
        w_cap = np.minimum(w_max, _times(kappa, s_abs))  # |θ̇| ≤ ω_max and ≤ κ|v|
        if "omega" in c and math.isfinite(al):
            w0 = c["omega"][:, None]
            w_lo, w_hi = np.maximum(w0 - al * t, -w_cap), np.minimum(w0 + al * t, w_cap)
            w_hi = np.maximum(w_hi, w_lo)
        else:
            w_lo, w_hi = -w_cap, w_cap
        # heading after k steps: θ0 + the sum of the rate bounds (either end of each step, for both integrators)
        dw_lo = np.minimum(w_lo[:, :-1], w_lo[:, 1:]) * dt
        dw_hi = np.maximum(w_hi[:, :-1], w_hi[:, 1:]) * dt
        th0 = c["theta"][:, None]
        h_lo = th0 + np.concatenate([np.zeros((n, 1)), np.cumsum(dw_lo, axis=1)], axis=1) - slip
        h_hi = th0 + np.concatenate([np.zeros((n, 1)), np.cumsum(dw_hi, axis=1)], axis=1) + slip
        d_lo, d_hi = np.minimum(h_lo[:, :-1], h_lo[:, 1:]), np.maximum(h_hi[:, :-1], h_hi[:, 1:])
        sp = (np.minimum(s_lo[:, :-1], s_lo[:, 1:]), np.maximum(s_hi[:, :-1], s_hi[:, 1:]))
        ux = _product(sp, _cos_range(d_lo, d_hi))
        uy = _product(sp, _cos_range(d_lo - 0.5 * math.pi, d_hi - 0.5 * math.pi))
        lo = np.stack([c["x"][:, None] + np.cumsum(ux[0], axis=1) * dt,
                       c["y"][:, None] + np.cumsum(uy[0], axis=1) * dt], axis=-1)
        hi = np.stack([c["x"][:, None] + np.cumsum(ux[1], axis=1) * dt,
                       c["y"][:, None] + np.cumsum(uy[1], axis=1) * dt], axis=-1)
        return lo, hi


def _times(a: float, t: np.ndarray) -> np.ndarray:
    """a · t with ∞ · 0 = 0 (an unlimited rate over no time changes nothing)."""
    return np.where(t == 0.0, 0.0, a * np.where(t == 0.0, 1.0, t))


def _bounds(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x, x


def _propagate(p0: tuple[np.ndarray, np.ndarray], v0: tuple[np.ndarray, np.ndarray], u_lo: Any, u_hi: Any,
               k: float, dt: float, steps: int) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """Interval bounds ((p_lo, p_hi), (v_lo, v_hi)), each (N, steps+1), of v̇ = u − k v, ṗ = v with
    u ∈ [u_lo, u_hi] (scalars or (N, steps) per step), by the env-step recursion v' = v (1 − k dt)
    + u dt; a position step uses the wider of v and v' (explicit and semi-implicit Euler alike).
    Exact extremes of this linear system: p and v are monotone in every u and in v0 (1 − k dt > 0)."""
    n = len(p0[0])
    # step-major (steps+1, N) while iterating, so each step writes one contiguous row
    ul = np.ascontiguousarray(np.broadcast_to(u_lo, (n, steps)).T)
    uh = np.ascontiguousarray(np.broadcast_to(u_hi, (n, steps)).T)
    decay = 1.0 - k * dt
    pl, ph, vl, vh = (np.empty((steps + 1, n)) for _ in range(4))
    pl[0], ph[0], vl[0], vh[0] = p0[0], p0[1], v0[0], v0[1]
    for j in range(steps):
        vl[j + 1] = vl[j] * decay + ul[j] * dt
        vh[j + 1] = vh[j] * decay + uh[j] * dt
        pl[j + 1] = pl[j] + dt * np.minimum(vl[j], vl[j + 1])
        ph[j + 1] = ph[j] + dt * np.maximum(vh[j], vh[j + 1])
    return (pl.T, ph.T), (vl.T, vh.T)


def _cos_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of cos over [lo, hi] elementwise."""
    two_pi = 2.0 * math.pi
    top = np.ceil(lo / two_pi) * two_pi <= hi  # a multiple of 2π inside: cos reaches 1
    bottom = np.ceil((lo - math.pi) / two_pi) * two_pi + math.pi <= hi  # an odd multiple of π: −1
    a, b = np.cos(lo), np.cos(hi)
    return np.where(bottom, -1.0, np.minimum(a, b)), np.where(top, 1.0, np.maximum(a, b))


def _product(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The interval product [a] · [b] (extremes at the corners)."""
    corners = np.stack([a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]])
    return corners.min(axis=0), corners.max(axis=0)


def boxes_in_crash_set(task: TaskSpec, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per box (..., 2 corners lo/hi): lies wholly past one wall's margin line or inside one
    obstacle's collision zone (``TaskSpec.collides``; the zone is convex, so its corners decide).
    Only boxes no wider than the widest zone are tested against the obstacles."""
    (x_lo, x_hi), (y_lo, y_hi) = task.map_bounds
    m = task.collision_margin
    out = (hi[..., 0] < x_lo + m) | (lo[..., 0] > x_hi - m) | (hi[..., 1] < y_lo + m) | (lo[..., 1] > y_hi - m)
    if not task.obstacles:
        return out
    _, halves = task._obstacle_arrays
    widest = 2.0 * (halves.max(axis=0) + m)  # [m] per axis
    narrow = ~out & (hi[..., 0] - lo[..., 0] <= widest[0]) & (hi[..., 1] - lo[..., 1] <= widest[1])
    bl, bh = lo[narrow], hi[narrow]
    inside = np.zeros(len(bl), dtype=bool)
    for box in task.obstacles:
        c, h = np.asarray(box.center), np.asarray(box.half_extents)
        if task.collision_shape == "box":
            inside |= np.all((bl >= c - h - m) & (bh <= c + h + m), axis=-1)
        else:
            corners = (bl, bh, np.stack([bl[:, 0], bh[:, 1]], axis=-1), np.stack([bh[:, 0], bl[:, 1]], axis=-1))
            inside |= np.all([box.distance(p) < m for p in corners], axis=0)
    out[narrow] = inside
    return out


def boxes_touch_end(task: TaskSpec, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per box: it meets the goal disc or the trap (a trajectory in it may end there instead)."""
    g = np.asarray(task.goal.center)
    near = np.clip(g, lo, hi)
    out = np.linalg.norm(near - g, axis=-1) <= task.goal.radius
    if task.trap is not None:
        t_lo, t_hi = np.asarray(task.trap.lower), np.asarray(task.trap.upper)
        out |= np.all((lo <= t_hi) & (hi >= t_lo), axis=-1)
    return out


# ---- the analytic turnover bound ----------------------------------------------------------------
def stopping_angle(omega: np.ndarray, alpha_max: float, k: float = 0.0) -> np.ndarray:
    """[rad] the pitch turned while |ω| is braked to 0 at α_max with rate drag k = C_ψ/I_yy:
    ω²/(2 α_max) without drag, |ω|/k − (α_max/k²) ln(1 + k|ω|/α_max) with it (module doc)."""
    w = np.abs(np.asarray(omega, dtype=np.float64))
    if k <= 0.0:
        return w**2 / (2.0 * alpha_max)
    return w / k - (alpha_max / k**2) * np.log1p(k * w / alpha_max)


def turnover_certain(psi: np.ndarray, omega: np.ndarray, alpha_max: float, limit: float,
                     k: float = 0.0) -> np.ndarray:
    """The analytic bound: sign(ω) ψ + Δψ_stop(|ω|) > limit (|ψ| + ω²/(2 α_max) > limit for ω
    toward the turnover and no drag), or already |ψ| > limit."""
    psi, omega = np.asarray(psi, dtype=np.float64), np.asarray(omega, dtype=np.float64)
    return (np.sign(omega) * psi + stopping_angle(omega, alpha_max, k) > limit) | (np.abs(psi) > limit)


def turnover_time(psi: np.ndarray, omega: np.ndarray, alpha_max: float, k: float, limit: float) -> np.ndarray:
    """[s] when ψ crosses the turnover angle under full counter-torque (the latest turnover any
    control can reach), where ``turnover_certain``; 0 if already beyond; inf elsewhere."""
    psi, omega = np.asarray(psi, dtype=np.float64), np.asarray(omega, dtype=np.float64)
    s0, w = np.sign(omega) * psi, np.abs(omega)
    sure = turnover_certain(psi, omega, alpha_max, limit, k)

    def angle(t: np.ndarray) -> np.ndarray:  # ψ toward the turnover, ω̇ = −α_max − k ω
        if k <= 0.0:
            return s0 + w * t - 0.5 * alpha_max * t**2
        return s0 + (w + alpha_max / k) * (1.0 - np.exp(-k * t)) / k - alpha_max * t / k

    t_stop = w / alpha_max if k <= 0.0 else np.log1p(k * w / alpha_max) / k
    lo, hi = np.zeros_like(w), t_stop.copy()
    for _ in range(48):  # bisection: the angle rises on [0, t_stop]
        mid = 0.5 * (lo + hi)
        up = angle(mid) > limit
        hi, lo = np.where(up, mid, hi), np.where(up, lo, mid)
    return np.where(np.abs(psi) > limit, 0.0, np.where(sure, hi, np.inf))


# ---- the test of a task -------------------------------------------------------------------------
def doom_test(task: TaskSpec, model: SystemModel, spec: ProblemSpec) -> DoomTest | None:
    """The test for ``task`` with the (specialised) OC ``model`` of ``spec``, or None where nothing
    is doomed (module doc: the point mass) or the robot's limits are unknown."""
    from pgbaselines.baselines.oc.selection import DEFAULT_TURNOVER_ANGLE

    steps = max(1, math.ceil(DOOM_HORIZON / task.dt - 1e-9))
    common = dict(env_dt=float(task.dt), steps=steps, oc_dt=float(spec.dt), gamma_step=float(spec.gamma_step))
    if task.robot_type == "quadrotor" and model.name == "planar_quad6d":
        (f_lo, f_hi), _ = model.control_bounds
        turnover = float(dict(task.extra).get("turnover_angle", DEFAULT_TURNOVER_ANGLE))
        params = dict(model.params, thrust_min=float(f_lo), thrust_max=float(f_hi), turnover=turnover)
        return DoomTest("quadrotor", tuple(params.items()), **common)  # type: ignore[arg-type]
    if task.robot_type == "car" and isinstance(task.dynamics, CarLimits):
        d = task.dynamics
        inf = math.inf
        slip = 0.0
        if d.steering_max is not None:  # a steered car's velocity points up to the slip angle off its heading
            slip = math.atan(0.5 * math.tan(d.steering_max))
        params = {"v_min": d.speed_min, "v_max": d.speed_max,
                  "accel_max": inf if d.accel_max is None else d.accel_max,
                  "omega_max": inf if d.turn_rate_max is None else d.turn_rate_max,
                  "kappa": inf if d.turn_rate_per_speed is None else d.turn_rate_per_speed,
                  "turn_accel_max": inf if d.turn_accel_max is None else d.turn_accel_max, "slip": slip,
                  "model_speed": float(dict(model.params).get("v", math.nan))}
        if "omega" in model.control_names:  # the Dubins car's turn-rate control bound
            lo, hi = model.control_bounds[model.control_names.index("omega")]
            params["omega_max"] = min(params["omega_max"], max(abs(lo), abs(hi)))
        return DoomTest("car", tuple((k, float(v)) for k, v in params.items()), **common)  # type: ignore[arg-type]
    return None

