"""The optimal-control problem of the paper (eq. "mpc for car" + the quadrotor's trap term).

    min_{u_0:H−1}  Σ_{k=0}^{H−1} γ^{k+1} [(p_k − p*)ᵀQ(p_k − p*) − (p_k − p̂_trap)ᵀW(p_k − p̂_trap)]
                   + u_kᵀ R u_k  (+ ρ·s, soft terminal set)
    s.t.  x_{k+1} = F(x_k, u_k)            discrete model (forward Euler or RK4), k = 0..H−1
          x_0 = start                       (a parameter of the NLP: built once, solved many times)
          p ∉ O_i (inflated) at each knot k = 1..H and at ``obstacle_checks − 1`` points of the
          straight segment before it (fast robots move far between knots and cut corners)
          p_k in the map (shrunk), bounds on other states and on u
          |p_H − p*|² ≤ (shrink·r_goal)² + s,  s ≥ 0     (s ≡ 0 for a hard goal)

Obstacle keep-out: each obstacle, inflated by the TaskSpec's collision margin (a rounded box for
``collision_shape = "round"``, a box for ``"box"``), is covered by the smallest superellipse
Σ_i |(p_i − c_i)/a_i|^P ≤ 1 (P even, so the constraint Σ_i ((p_i − c_i)/a_i)^P ≥ 1 is smooth and
polynomial), with a_i = s·(h_i + margin) + safety and s the smallest scale containing the shape.
γ here is the discount per *OC* step, γ_env^(dt/dt_env). Positions in [m], time in [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pgbaselines.baselines.oc.config import OCConfig, label_discount_per_second, resolve_solver
from pgbaselines.baselines.oc.models import SystemModel
from pgbaselines.baselines.oc.selection import ModelChoice
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import TaskSpec


@dataclass(frozen=True)
class Superellipse:
    """Keep-out region Σ_i ((p_i − c_i)/a_i)^P ≤ 1 [m]."""

    center: tuple[float, float]
    semi_axes: tuple[float, float]
    power: int

    def level(self, positions: np.ndarray) -> np.ndarray:
        d = (np.asarray(positions, dtype=float) - np.asarray(self.center)) / np.asarray(self.semi_axes)
        return np.sum(d**self.power, axis=-1)

    def contains(self, positions: np.ndarray) -> np.ndarray:
        return self.level(positions) < 1.0


def cover(half: tuple[float, float], margin: float, shape: str, power: int, safety: float) -> tuple[float, float]:
    """Semi-axes of the smallest axis-scaled superellipse (power P) containing the box of half
    extents ``half`` inflated by ``margin`` (rounded corners for ``shape="round"``), + safety."""
    hx, hy = half
    ax, ay = hx + margin, hy + margin
    t = np.linspace(0.0, np.pi / 2, 181)
    if shape == "round":  # boundary of the Minkowski sum box ⊕ disc(margin): corner arc + edges
        pts = np.stack([hx + margin * np.cos(t), hy + margin * np.sin(t)], axis=-1)
    else:
        pts = np.array([[ax, ay]])
    scale = float(np.max(np.sum((pts / np.array([ax, ay])) ** power, axis=-1)) ** (1.0 / power))
    scale = max(scale, 1.0)
    return (scale * ax + safety, scale * ay + safety)


@dataclass(frozen=True)
class ProblemSpec:
    """Everything the NLP needs, decoupled from the TaskSpec (the LQ test builds one by hand)."""

    model: SystemModel
    position_in_state: tuple[int, int]
    horizon: int
    dt: float  # [s]
    gamma_step: float  # discount per OC step
    integrator: str
    Q: tuple[float, float]
    R: tuple[float, ...]
    goal_center: tuple[float, float]  # p*
    goal_radius: float | None = None  # terminal set radius [m]; None = no terminal set
    goal_mode: str = "none"  # "soft" | "hard" | "none"
    goal_weight: float = 1000.0
    W: tuple[float, float] = (0.0, 0.0)
    trap_center: tuple[float, float] | None = None  # p̂_trap
    obstacles: tuple[Superellipse, ...] = ()
    obstacle_checks: int = 1  # keep-out points per step (segment points before each knot + the knot)
    position_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    state_bounds: tuple[tuple[float, float], ...] | None = None  # per OC component, ±inf allowed
    control_bounds: tuple[tuple[float, float], ...] | None = None
    # per OC component: the range a start may take (the model's physical bounds where it has them,
    # else ``state_bounds``); a start outside ``state_bounds`` but inside these is solved with the
    # state bounds widened to contain it (``solve.OCSolver.solve``)
    start_bounds: tuple[tuple[float, float], ...] | None = None

    def start_feasible(self, states: np.ndarray) -> np.ndarray:
        """Starts that satisfy the keep-out and start-bound constraints (so the NLP can be feasible)."""
        x = np.asarray(states, dtype=float)
        p = x[..., list(self.position_in_state)]
        ok = np.ones(x.shape[:-1], dtype=bool)
        for ob in self.obstacles:
            ok &= ~ob.contains(p)
        if self.position_bounds is not None:
            for i, (lo, hi) in enumerate(self.position_bounds):
                ok &= (p[..., i] >= lo) & (p[..., i] <= hi)
        bounds = self.start_bounds if self.start_bounds is not None else self.state_bounds
        if bounds is not None:
            for i, (lo, hi) in enumerate(bounds):
                if i not in self.position_in_state:
                    ok &= (x[..., i] >= lo) & (x[..., i] <= hi)
        return ok


CHECK_SPACING = 0.3  # [m] largest distance between keep-out checks with obstacle_checks = 0 (auto)


def max_speed(model: SystemModel, state_bounds: dict[str, tuple[float, float]],
              control_bounds: tuple[tuple[float, float], ...]) -> float:
    """Largest speed [m/s] along one axis the model can reach, from its constant speed, speed
    states or velocity controls (0 if unknown)."""
    params = dict(model.params)
    if "v" in params:
        return abs(params["v"])
    speeds = [max(abs(lo), abs(hi)) for n, (lo, hi) in state_bounds.items() if n in ("v", "v_x", "v_y", "v_z")]
    speeds += [max(abs(lo), abs(hi)) for n, (lo, hi) in zip(model.control_names, control_bounds, strict=True)
               if n in ("v", "v_x", "v_y", "v_z")]
    finite = [s for s in speeds if np.isfinite(s)]
    return max(finite) if finite else 0.0


def default_R(model: SystemModel, bounds: tuple[tuple[float, float], ...]) -> tuple[float, ...]:
    # R_i = 0.1 / (half range of u_i)²: a full-scale control costs 0.1 per OC step.
    return tuple(0.1 / max(((hi - lo) / 2.0) ** 2, 1e-12) for lo, hi in bounds)


def problem_from_task(choice: ModelChoice, task: TaskSpec, cfg: OCConfig) -> ProblemSpec:
    """The paper's MPC problem for ``task`` with the selected model."""
    model = choice.model
    cfg = resolve_solver(cfg, model.name)
    cbounds = tuple(cfg.control_bounds) or model.control_bounds
    if len(cbounds) != model.n_controls:
        raise ConfigError(
            f"control_bounds: {model.name} has {model.n_controls} controls ({', '.join(model.control_names)}), "
            f"got {len(cbounds)} bounds"
        )
    if any(lo > hi for lo, hi in cbounds):
        raise ConfigError(f"control_bounds: low above high in {cbounds}")
    R = tuple(cfg.R) or default_R(model, cbounds)
    if len(R) != model.n_controls:
        raise ConfigError(f"R: {model.name} has {model.n_controls} controls, got {len(R)} weights")
    sb = {n: (lo, hi) for n, lo, hi in model.state_bounds}
    for n, lo, hi in cfg.state_bounds:
        if n not in model.state_names:
            raise ConfigError(f"state_bounds: {n!r} is not a {model.name} state; valid: {', '.join(model.state_names)}")
        sb[n] = (lo, hi)
    phys = {n: (min(lo, sb.get(n, (lo, hi))[0]), max(hi, sb.get(n, (lo, hi))[1]))
            for n, lo, hi in model.physical_bounds}
    m, safety = task.collision_margin, cfg.safety_margin
    (x_lo, x_hi), (y_lo, y_hi) = task.map_bounds
    pos_bounds = ((x_lo + m + safety, x_hi - m - safety), (y_lo + m + safety, y_hi - m - safety))
    obstacles = tuple(
        Superellipse(b.center, cover(b.half_extents, m, task.collision_shape, cfg.obstacle_power, safety),
                     cfg.obstacle_power)
        for b in task.obstacles
    )
    trap = task.trap.center if task.trap is not None else None
    return ProblemSpec(
        model=model,
        position_in_state=choice.position_in_state,
        horizon=cfg.horizon,
        dt=cfg.dt,
        # discount per OC step of dt seconds (config.LABEL_DISCOUNT_BY_ROBOT)
        gamma_step=label_discount_per_second(task.robot_type, cfg.label_gamma, task.dt) ** cfg.dt,
        integrator=cfg.integrator,
        Q=cfg.Q,
        R=R,
        goal_center=task.goal.center,
        goal_radius=cfg.goal_shrink * task.goal.radius,
        goal_mode=cfg.goal_constraint,
        goal_weight=cfg.goal_weight,
        W=cfg.W if trap is not None else (0.0, 0.0),
        trap_center=trap,
        obstacles=obstacles,
        obstacle_checks=cfg.obstacle_checks or max(1, math.ceil(max_speed(model, sb, cbounds) * cfg.dt / CHECK_SPACING
                                                                  - 1e-9)),
        position_bounds=pos_bounds,
        state_bounds=tuple(sb.get(n, (-np.inf, np.inf)) for n in model.state_names),
        control_bounds=cbounds,
        start_bounds=tuple(phys.get(n, sb.get(n, (-np.inf, np.inf))) for n in model.state_names),
    )
