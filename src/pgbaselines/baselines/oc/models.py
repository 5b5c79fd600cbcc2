"""Robot system models of paper Table I, written once for casadi and numpy.

Each model is the ODE ẋ = g(x, u) of paper §III-B ("Robot System Model"). The right-hand side is
a plain function of the state and control *components* and an ``ops`` namespace (sin, cos, tan),
so one definition serves the IPOPT problem (casadi SX/MX) and numpy (dataset checks, tests,
plots). Discretisations: forward Euler x_{k+1} = x_k + dt·g(x_k, u_k) (the paper's choice) and
classical RK4.

Models (names are the config values of ``model = "..."``):

- ``dubins3d``: 3D Dubins car (paper §IV-A), x = (x, y, θ), u = ω [rad/s], constant speed v [m/s].
- ``ext_dubins5d``: 5D extended Dubins car, x = (x, y, θ, v, ω), u = (a [m/s²], α [rad/s²]).
- ``bicycle4d``: 4D kinematic bicycle with the steering angle as state (Table I caption:
  "positions, heading and specifically steering angle"), x = (x, y, θ, δ), u = (v [m/s],
  δ̇ [rad/s]), θ̇ = v tan(δ)/L. We pick the δ variant (not (x, y, θ, v)) to follow the paper's
  caption; it fails criterion 1 on CarNav (no "delta" in the observation), as it should.
- ``planar_quad6d``: 6D planar quadrotor (paper eq. "planar quadrotor main"),
  x = (x, v_x, z, v_z, ψ, ω), u = (F1, F2) [N].
- ``point_mass4d``: planar force-driven point mass, a damped double integrator per axis,
  x = (x, y, v_x, v_y), u = (u_x, u_y) ∈ [−1, 1]², m·v̇ = gear·u − c·v (PointMaze's ball:
  ``envs/pointmaze.py``; m [kg], c [N s/m], gear [N] from the TaskSpec's ``PointMassParams``).
- ``pointmass3d``: 3D kinematic point mass, x = (x, y, z), u = (v_x, v_y, v_z) [m/s] (translation
  only, Table I caption).
- ``rotation6d``: 6D attitude model, x = (φ, θ, ψ, p, q, r), u = body torques [N m] (no position:
  it always fails criterion 2 for a navigation task; listed so that Table I is complete).

State names match the TaskSpec component names of the suite's envs ("x", "y", "theta", "v",
"omega" for the car; "x", "v_x", "z", "v_z", "psi", "omega" for the quadrotor).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

NUMPY_OPS = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan)


def casadi_ops() -> SimpleNamespace:
    import casadi as ca

    return SimpleNamespace(sin=ca.sin, cos=ca.cos, tan=ca.tan)


Rhs = Callable[[Any, Sequence[Any], Sequence[Any], Mapping[str, float]], list[Any]]


@dataclass(frozen=True)
class SystemModel:
    """One robot system model ẋ = g(x, u) (paper §III-B).

    ``state_bounds`` are hard bounds of the optimal-control problem on non-position components
    ((name, low, high); positions are bounded by the map); ``sample_bounds`` the default intervals
    from which dataset starts draw those components; ``angle_names`` the periodic components
    (fed to the value network as sin/cos); ``nominal_control`` the control of the cold-start
    initial guess (zero turn rate, hover thrust, ...).
    """

    name: str
    robot_types: tuple[str, ...]
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    control_bounds: tuple[tuple[float, float], ...]
    position_names: tuple[str, ...]
    rhs: Rhs
    params: tuple[tuple[str, float], ...] = ()
    angle_names: tuple[str, ...] = ()
    state_bounds: tuple[tuple[str, float, float], ...] = ()
    sample_bounds: tuple[tuple[str, float, float], ...] = ()
    # (name, low, high): what the robot can reach in the task, filled by ``selection.specialise``
    # from the TaskSpec; the dataset's wide starts are drawn from it (``dataset.sample_starts``)
    physical_bounds: tuple[tuple[str, float, float], ...] = ()
    nominal_control: tuple[float, ...] | None = None
    description: str = ""

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    def param(self, name: str) -> float:
        return dict(self.params)[name]

    def with_params(self, **values: float) -> SystemModel:
        known = dict(self.params)
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise KeyError(f"model {self.name!r} has no parameter {unknown[0]!r}; valid: {', '.join(known)}")
        known.update({k: float(v) for k, v in values.items()})
        return dataclasses.replace(self, params=tuple(known.items()))

    def nominal(self) -> np.ndarray:
        if self.nominal_control is not None:
            return np.asarray(self.nominal_control, dtype=float)
        return np.array([min(max(0.0, lo), hi) for lo, hi in self.control_bounds])

    # ---- continuous and discrete dynamics -------------------------------------------------------
    def f(self, x: Any, u: Any) -> Any:
        """ẋ = g(x, u). casadi column vectors in → casadi column vector out; numpy arrays shaped
        (..., n) and (..., m) → numpy array (..., n)."""
        if _is_casadi(x) or _is_casadi(u):
            import casadi as ca

            xs = [x[i] for i in range(self.n_states)]
            us = [u[i] for i in range(self.n_controls)]
            return ca.vertcat(*self.rhs(casadi_ops(), xs, us, dict(self.params)))
        xa, ua = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        xs = [xa[..., i] for i in range(self.n_states)]
        us = [ua[..., i] for i in range(self.n_controls)]
        out = self.rhs(NUMPY_OPS, xs, us, dict(self.params))
        shape = np.broadcast_shapes(xa.shape[:-1], ua.shape[:-1])
        return np.stack([np.broadcast_to(np.asarray(c, dtype=float), shape) for c in out], axis=-1)

    def euler(self, x: Any, u: Any, dt: float) -> Any:
        """Forward Euler (paper §III-B): x_{k+1} = x_k + dt·g(x_k, u_k)."""
        return x + dt * self.f(x, u)

    def rk4(self, x: Any, u: Any, dt: float) -> Any:
        """Classical Runge–Kutta 4 with the control held over the step (zero-order hold)."""
        k1 = self.f(x, u)
        k2 = self.f(x + 0.5 * dt * k1, u)
        k3 = self.f(x + 0.5 * dt * k2, u)
        k4 = self.f(x + dt * k3, u)
        return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def step(self, x: Any, u: Any, dt: float, integrator: str = "rk4") -> Any:
        if integrator == "euler":
            return self.euler(x, u, dt)
        if integrator == "rk4":
            return self.rk4(x, u, dt)
        raise ValueError(f"unknown integrator {integrator!r}; valid: 'euler', 'rk4'")

    def simulate(self, x0: np.ndarray, controls: np.ndarray, dt: float, integrator: str = "rk4") -> np.ndarray:
        """States x_0..x_H (H+1, n) under controls (H, m), numpy."""
        xs = [np.asarray(x0, dtype=float)]
        for u in np.asarray(controls, dtype=float):
            xs.append(self.step(xs[-1], u, dt, integrator))
        return np.stack(xs)


def _is_casadi(v: Any) -> bool:
    mod = type(v).__module__
    return mod.startswith("casadi")


# ---- right-hand sides (units: m, s, rad, N, kg) -----------------------------------------------
def _dubins3d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # paper §IV-A: ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω; v [m/s] constant.
    _, _, th = x
    (om,) = u
    v = p["v"]
    return [v * ops.cos(th), v * ops.sin(th), om]


def _kinematic_car3d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # ẋ = v cos θ, ẏ = v sin θ, θ̇ = v κ: speed v [m/s] (reverse allowed) and curvature κ [1/m]
    # as controls, so the turn rate scales with the speed as a steered car's does.
    _, _, th = x
    v, kappa = u
    return [v * ops.cos(th), v * ops.sin(th), v * kappa]


def _ext_dubins5d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω, v̇ = a [m/s²], ω̇ = α [rad/s²].
    _, _, th, v, om = x
    a, al = u
    return [v * ops.cos(th), v * ops.sin(th), om, a, al]


def _bicycle4d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # kinematic bicycle (rear axle reference): θ̇ = v tan δ / L, δ̇ = steering rate; L [m].
    _, _, th, de = x
    v, dde = u
    return [v * ops.cos(th), v * ops.sin(th), v * ops.tan(de) / p["wheelbase"], dde]


def _planar_quad6d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # paper eq. (planar quadrotor main):
    #   v̇_x = −C_D^v v_x/m + (F1 + F2) sin ψ / m
    #   v̇_z = −(m g + C_D^v v_z)/m + (F1 + F2) cos ψ / m
    #   ω̇   = −C_D^ψ ω / I_yy + l (F1 − F2) / I_yy
    _, vx, _, vz, psi, om = x
    f1, f2 = u
    m, g, cdv, cdp, iyy, arm = p["mass"], p["gravity"], p["drag_v"], p["drag_psi"], p["inertia_yy"], p["arm"]
    return [
        vx,
        -cdv * vx / m + (f1 + f2) * ops.sin(psi) / m,
        vz,
        -(m * g + cdv * vz) / m + (f1 + f2) * ops.cos(psi) / m,
        om,
        -cdp * om / iyy + arm * (f1 - f2) / iyy,
    ]


def _point_mass4d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # ṗ = v, m v̇ = gear·u − c·v per axis (a slide joint with viscous damping c driven by a motor).
    _, _, vx, vy = x
    ux, uy = u
    m, c, gear = p["mass"], p["damping"], p["gear"]
    return [vx, vy, (gear * ux - c * vx) / m, (gear * uy - c * vy) / m]


def _pointmass3d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # ṗ = u (velocity-commanded point mass, translation only).
    return [u[0], u[1], u[2]]


def _rotation6d(ops: Any, x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float]) -> list[Any]:
    # ZYX Euler-angle kinematics + Euler's equations with a diagonal inertia [kg m²].
    ph, th, _, wp, wq, wr = x
    tx, ty, tz = u
    ixx, iyy, izz = p["inertia_xx"], p["inertia_yy"], p["inertia_zz"]
    return [
        wp + ops.sin(ph) * ops.tan(th) * wq + ops.cos(ph) * ops.tan(th) * wr,
        ops.cos(ph) * wq - ops.sin(ph) * wr,
        (ops.sin(ph) * wq + ops.cos(ph) * wr) / ops.cos(th),
        ((iyy - izz) * wq * wr + tx) / ixx,
        ((izz - ixx) * wp * wr + ty) / iyy,
        ((ixx - iyy) * wp * wq + tz) / izz,
    ]


# Quadrotor constants of QuadTrap-v1 (the paper's planar model, the defaults of envs/quad_trap.py's
# QuadTrapConfig): m [kg], l [m], I_yy [kg m²], drags, g [m/s²].
QUAD_DEFAULTS: tuple[tuple[str, float], ...] = (
    ("mass", 1.25),
    ("gravity", 9.81),
    ("drag_v", 0.25),
    ("drag_psi", 0.02255),
    ("inertia_yy", 0.125),
    ("arm", 0.3),
)
_HOVER = 1.25 * 9.81 / 2.0  # [N] per rotor

MODELS: dict[str, SystemModel] = {
    m.name: m
    for m in (
        SystemModel(
            name="dubins3d",
            robot_types=("car",),
            state_names=("x", "y", "theta"),
            control_names=("omega",),
            control_bounds=((-2.0, 2.0),),  # [rad/s], CarNav's commanded turn rate range
            position_names=("x", "y"),
            rhs=_dubins3d,
            params=(("v", 1.0),),  # [m/s] constant forward speed
            angle_names=("theta",),
            sample_bounds=(("theta", -math.pi, math.pi),),
            description="3D Dubins car (x, y, θ), u = ω, constant speed v",
        ),
        SystemModel(
            name="kinematic_car3d",
            robot_types=("car",),
            state_names=("x", "y", "theta"),
            control_names=("v", "kappa"),
            control_bounds=((-0.8, 2.0), (-1.0, 1.0)),  # [m/s], [1/m]; specialised from the TaskSpec
            position_names=("x", "y"),
            rhs=_kinematic_car3d,
            angle_names=("theta",),
            sample_bounds=(("theta", -math.pi, math.pi),),
            nominal_control=(0.0, 0.0),
            description="3D kinematic car (x, y, θ), u = (v, κ): speed and curvature, reverse allowed",
        ),
        SystemModel(
            name="ext_dubins5d",
            robot_types=("car",),
            state_names=("x", "y", "theta", "v", "omega"),
            control_names=("a", "alpha"),
            control_bounds=((-2.0, 2.0), (-4.0, 4.0)),  # [m/s²], [rad/s²]
            position_names=("x", "y"),
            rhs=_ext_dubins5d,
            angle_names=("theta",),
            state_bounds=(("v", -0.8, 2.0), ("omega", -2.0, 2.0)),  # CarNav's commanded ranges
            sample_bounds=(("theta", -math.pi, math.pi), ("v", 0.0, 1.0), ("omega", -0.5, 0.5)),
            description="5D extended Dubins car (x, y, θ, v, ω), u = (a, α)",
        ),
        SystemModel(
            name="bicycle4d",
            robot_types=("car",),
            state_names=("x", "y", "theta", "delta"),
            control_names=("v", "delta_rate"),
            control_bounds=((-0.8, 2.0), (-1.0, 1.0)),  # [m/s], [rad/s]
            position_names=("x", "y"),
            rhs=_bicycle4d,
            params=(("wheelbase", 0.3),),  # [m]
            angle_names=("theta",),
            state_bounds=(("delta", -0.6, 0.6),),  # [rad] steering limit
            sample_bounds=(("theta", -math.pi, math.pi), ("delta", -0.3, 0.3)),
            description="4D kinematic bicycle (x, y, θ, δ), u = (v, δ̇)",
        ),
        SystemModel(
            name="planar_quad6d",
            robot_types=("quadrotor",),
            state_names=("x", "v_x", "z", "v_z", "psi", "omega"),
            control_names=("F1", "F2"),
            control_bounds=((0.0, 2.0 * _HOVER), (0.0, 2.0 * _HOVER)),  # [N], straddles hover
            position_names=("x", "z"),
            rhs=_planar_quad6d,
            params=QUAD_DEFAULTS,
            # |v| ≤ 2 m/s: with 2 keep-out checks per 0.3 s step the checks are ≤ 0.3 m apart
            state_bounds=(("v_x", -2.0, 2.0), ("v_z", -2.0, 2.0), ("psi", -0.8, 0.8), ("omega", -4.0, 4.0)),
            sample_bounds=(("v_x", -0.5, 0.5), ("v_z", -0.5, 0.5), ("psi", -0.2, 0.2), ("omega", -0.3, 0.3)),
            nominal_control=(_HOVER, _HOVER),
            description="6D planar quadrotor (x, v_x, z, v_z, ψ, ω), u = (F1, F2)",
        ),
        SystemModel(
            name="point_mass4d",
            robot_types=("point_mass",),
            state_names=("x", "y", "v_x", "v_y"),
            control_names=("u_x", "u_y"),
            control_bounds=((-1.0, 1.0), (-1.0, 1.0)),  # the env's action box
            position_names=("x", "y"),
            rhs=_point_mass4d,
            # PointMaze's ball (gymnasium-robotics point.xml): sphere r = 0.1 m of density 1000,
            # slide damping 1, motor gear 100; ``selection.specialise`` reads them from the TaskSpec
            params=(("mass", 4.0 / 3.0 * math.pi * 0.1**3 * 1000.0), ("damping", 1.0), ("gear", 100.0)),
            state_bounds=(("v_x", -5.0, 5.0), ("v_y", -5.0, 5.0)),  # [m/s] the env's speed clip
            sample_bounds=(("v_x", -1.0, 1.0), ("v_y", -1.0, 1.0)),
            nominal_control=(0.0, 0.0),
            description="planar point mass (x, y, v_x, v_y), u = force / gear, damped double integrator",
        ),
        SystemModel(
            name="pointmass3d",
            robot_types=("quadrotor",),
            state_names=("x", "y", "z"),
            control_names=("v_x", "v_y", "v_z"),
            control_bounds=((-2.0, 2.0),) * 3,  # [m/s]
            position_names=("x", "y", "z"),
            rhs=_pointmass3d,
            description="3D kinematic point mass (x, y, z), u = velocity",
        ),
        SystemModel(
            name="rotation6d",
            robot_types=("quadrotor",),
            state_names=("phi", "theta", "psi", "p", "q", "r"),
            control_names=("tau_x", "tau_y", "tau_z"),
            control_bounds=((-1.0, 1.0),) * 3,  # [N m]
            position_names=(),
            rhs=_rotation6d,
            params=(("inertia_xx", 0.0123), ("inertia_yy", 0.0123), ("inertia_zz", 0.0224)),
            state_bounds=(("theta", -1.2, 1.2),),
            description="6D attitude model (φ, θ, ψ, p, q, r), u = body torques",
        ),
    )
}


def get_model(name: str) -> SystemModel:
    if name not in MODELS:
        raise KeyError(name)
    return MODELS[name]
