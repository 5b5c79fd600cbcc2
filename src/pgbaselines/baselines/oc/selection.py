"""Model selection from RL info (paper §III-B, "Robot System Model").

Candidates come from the robot type (paper Table I); each is checked against the paper's two
criteria:

1. the OC state components are a subset of the RL state components (by name, against
   ``TaskSpec.state_components``);
2. the task reward can be written in the OC state, r(s) := r(x): the suite's rewards depend only
   on the 2D position ``TaskSpec.position_names``, so those names must be OC state components.

and, for the automatic choice, one of this suite's own (the paper is silent; the paper's tasks
all pass it):

3. a constant-speed model must be able to turn around on the map: its U-turn diameter
   2 v / ω_max (after ``specialise``) at most ``TURN_AROUND_SHARE`` of the map's shorter side.
   A car that cannot turn away from a wall it faces has no feasible MPC solution from a large
   share of the starts (HighwayNav-v1: the Dubins car at v = 3 m/s, ω ≤ 0.54 rad/s turns on an
   11.2 m circle in a 40 m yard, and 40 % of the uniform starts were infeasible).

The default is the simplest passing candidate (fewest states; ties in Table I order): the 3D
Dubins car for CarNav, the 3D kinematic car for HighwayNav, the 6D planar quadrotor for
quadrotors. ``model = "..."`` in the config
overrides it; a model that fails a criterion is refused with a ``ConfigError`` naming the
criterion and the components.
"""

from __future__ import annotations

from dataclasses import dataclass

from pgbaselines.baselines.oc.models import MODELS, SystemModel
from pgbaselines.core.config_tools import ConfigError
from pgbaselines.envs.task_spec import CarLimits, PointMassParams, QuadrotorParams, TaskSpec

# Paper Table I, per robot type, in the table's order.
CANDIDATES: dict[str, tuple[str, ...]] = {
    "car": ("dubins3d", "kinematic_car3d", "ext_dubins5d", "bicycle4d"),
    "quadrotor": ("planar_quad6d", "rotation6d", "pointmass3d"),
    "point_mass": ("point_mass4d",),  # not in Table I: the force-driven ball of PointMaze
}

# The constants come from the TaskSpec's typed ``dynamics`` (CarLimits, QuadrotorParams); an env
# that does not declare them may give them in ``TaskSpec.extra`` under one of these names (first
# match wins), so that an env written against a bag of named constants still specialises.
_QUAD_ALIASES: dict[str, tuple[str, ...]] = {
    "mass": ("mass", "m"),
    "gravity": ("gravity", "g"),
    "drag_v": ("drag_v", "C_D_v", "cd_v", "drag_lin"),
    "drag_psi": ("drag_psi", "C_D_psi", "cd_psi", "drag_rot"),
    "inertia_yy": ("inertia_yy", "I_yy", "Iyy", "inertia"),
    "arm": ("arm", "arm_length", "l"),
}
_THRUST_ALIASES = (("thrust_min", "F_min", "f_min"), ("thrust_max", "F_max", "f_max"))
TURN_AROUND_SHARE = 0.2  # criterion 3: largest U-turn diameter of a constant-speed model / shorter map side
# the quadrotor's pitch beyond which the RL episode ends as a crash, when the TaskSpec does not say
# (``extra["turnover_angle"]``): QuadTrap's 1.4 rad, the authors' env limit
DEFAULT_TURNOVER_ANGLE = 1.4  # [rad]


@dataclass(frozen=True)
class CriterionCheck:
    model: str
    criterion1_missing: tuple[str, ...]  # OC components absent from the RL state
    criterion2_missing: tuple[str, ...]  # reward (position) components absent from the OC state
    criterion3: str = ""  # why a constant-speed model cannot turn around on the map ("" = it can)

    @property
    def passes(self) -> bool:
        return not self.criterion1_missing and not self.criterion2_missing and not self.criterion3

    def reason(self, task: TaskSpec) -> str:
        parts = []
        if self.criterion1_missing:
            parts.append(
                f"criterion 1 (OC state ⊂ RL state) fails: {', '.join(self.criterion1_missing)} not in the "
                f"RL state ({', '.join(task.state_names)})"
            )
        if self.criterion2_missing:
            parts.append(
                f"criterion 2 (reward expressible in the OC state) fails: reward components "
                f"{', '.join(self.criterion2_missing)} not in the OC state"
            )
        if self.criterion3:
            parts.append(f"criterion 3 (turns around on the map) fails: {self.criterion3}")
        return "; ".join(parts) or "passes"


@dataclass(frozen=True)
class ModelChoice:
    """The selected model with its constants filled in, and where its state sits in the
    observation (``obs_indices[i]`` = observation index of OC component i)."""

    model: SystemModel
    obs_indices: tuple[int, ...]
    position_in_state: tuple[int, int]  # indices of TaskSpec.position_names inside the OC state
    checks: tuple[CriterionCheck, ...]


def check_model(model: SystemModel, task: TaskSpec) -> CriterionCheck:
    rl = set(task.state_names)
    missing1 = tuple(n for n in model.state_names if n not in rl)
    missing2 = tuple(n for n in task.position_names if n not in model.state_names)
    third = ""
    if not missing1 and not missing2:
        third = turn_around_problem(specialise(model, task, {}), task)
    return CriterionCheck(model.name, missing1, missing2, third)


def turn_around_problem(model: SystemModel, task: TaskSpec) -> str:
    """Criterion 3 (module doc): "" when the model has no constant speed or turns around within
    ``TURN_AROUND_SHARE`` of the map's shorter side, else why not."""
    params = dict(model.params)
    if "v" not in params or "omega" not in model.control_names:
        return ""
    lo, hi = model.control_bounds[model.control_names.index("omega")]
    w_max = max(abs(lo), abs(hi))
    side = min(hi - lo for lo, hi in task.map_bounds)
    diameter = 2.0 * abs(params["v"]) / w_max if w_max > 0 else float("inf")  # [m]
    if diameter <= TURN_AROUND_SHARE * side:
        return ""
    return (f"U-turn diameter 2v/ω_max = {diameter:.1f} m (v = {params['v']:g} m/s, ω_max = {w_max:.3g} rad/s) "
            f"> {TURN_AROUND_SHARE:g} × the map's shorter side {side:g} m")


def _param_from_extra(task: TaskSpec, aliases: tuple[str, ...]) -> float | None:
    extra = dict(task.extra)
    for key in aliases:
        if key in extra:
            return float(extra[key])
    return None


def _quad_params(task: TaskSpec) -> tuple[dict[str, float], tuple[float | None, float | None]]:
    """The quadrotor model's constants and thrust range [N] from the TaskSpec."""
    d = task.dynamics
    if isinstance(d, QuadrotorParams):
        return ({"mass": d.mass, "gravity": d.gravity, "drag_v": d.drag_v, "drag_psi": d.drag_psi,
                 "inertia_yy": d.inertia_yy, "arm": d.arm}, (d.thrust_min, d.thrust_max))
    found = {k: v for k, al in _QUAD_ALIASES.items() if (v := _param_from_extra(task, al)) is not None}
    lo, hi = (_param_from_extra(task, al) for al in _THRUST_ALIASES)
    return found, (lo, hi)


def quad_physical_bounds(model: SystemModel, task: TaskSpec) -> tuple[tuple[str, float, float], ...]:
    """The planar quadrotor's state ranges up to what the robot can reach in the task (the range
    the dataset's wide starts are drawn from, ``dataset.sample_starts``):

    - |v_x|, |v_z| ≤ √(a_up · h) [m/s]: the speed reached from rest over half the map's height
      h [m] at the largest net climb acceleration a_up = 2 F_max / m − g [m/s²] (QuadTrap-v1:
      a_up = 7.79, h = 10 → 8.8 m/s; a fall from the ceiling with the rotors at their minimum
      reaches less, √(2 · 1.8 · 10) = 6.0 m/s). The drag-limited speed (137 m/s) is never
      reached in the room.
    - |ψ| ≤ the turnover angle (``extra["turnover_angle"]``, else 1.4 rad): beyond it the
      episode ends as a crash.
    - |ω| ≤ √(2 α ψ_max) [rad/s]: the pitch rate reached from level by the largest torque
      (α = l (F_max − F_min) / I_yy [rad/s²]) before turning over (QuadTrap-v1: α = 14.4 → 6.3 rad/s).
    """
    (f_lo, f_hi) = model.control_bounds[0]
    m, g, arm, inertia = (model.param(k) for k in ("mass", "gravity", "arm", "inertia_yy"))
    z_lo, z_hi = task.map_bounds[1]
    a_up = max(2.0 * f_hi / m - g, 0.0)
    v_max = (a_up * (z_hi - z_lo)) ** 0.5
    extra = dict(task.extra)
    psi_max = float(extra.get("turnover_angle", DEFAULT_TURNOVER_ANGLE))
    omega_max = (2.0 * arm * (f_hi - f_lo) / inertia * psi_max) ** 0.5
    return (("v_x", -v_max, v_max), ("v_z", -v_max, v_max), ("psi", -psi_max, psi_max),
            ("omega", -omega_max, omega_max))


def _car_limits(task: TaskSpec) -> CarLimits | None:
    """The car's limits from the TaskSpec (typed, or the named constants of ``extra``)."""
    if isinstance(task.dynamics, CarLimits):
        return task.dynamics
    extra = dict(task.extra)
    v_min, v_max = extra.get("v_min", extra.get("speed_min")), extra.get("v_max", extra.get("speed_max"))
    if v_min is None or v_max is None or not v_min < v_max:
        return None
    return CarLimits(speed_min=v_min, speed_max=v_max, turn_rate_max=extra.get("omega_max"),
                     turn_rate_per_speed=extra.get("turn_rate_per_speed"), accel_max=extra.get("accel_max"),
                     turn_accel_max=extra.get("alpha_max"))


def specialise(model: SystemModel, task: TaskSpec | None, overrides: dict[str, float]) -> SystemModel:
    """Fill model constants from the TaskSpec (quadrotor m, l, I_yy, drags, g, thrust limits; car
    speed, turn-rate and acceleration limits), then apply the config's ``model_params`` overrides."""
    import dataclasses

    if task is not None and model.name == "planar_quad6d":
        found, (lo, hi) = _quad_params(task)
        model = model.with_params(**found)
        if lo is not None and hi is not None:
            model = dataclasses.replace(model, control_bounds=((lo, hi), (lo, hi)))
        hover = model.param("mass") * model.param("gravity") / 2.0
        model = dataclasses.replace(model, nominal_control=(hover, hover),
                                    physical_bounds=quad_physical_bounds(model, task))
    if task is not None and model.name == "point_mass4d" and isinstance(task.dynamics, PointMassParams):
        model = _specialise_point_mass(model, task.dynamics)
    if task is not None and model.robot_types == ("car",):
        limits = _car_limits(task)
        if limits is not None:
            model = _specialise_car(model, limits)
    if overrides:
        try:
            model = model.with_params(**overrides)
        except KeyError as err:
            raise ConfigError(f"model_params: {err.args[0]}") from None
    return model


def _specialise_point_mass(model: SystemModel, d: PointMassParams) -> SystemModel:
    """The ball's mass, damping and gear into the model; the MPC's speed bound is the env's clip,
    and a state the env can show (the clip, then one physics step of full force at the env step:
    speed_max + gear·dt/m, PointMaze 5.24 m/s) bounds the dataset's wide starts."""
    import dataclasses

    model = model.with_params(mass=d.mass, damping=d.damping, gear=d.gear)
    reach = d.speed_max + d.gear * d.physics_dt * d.frame_skip / d.mass  # [m/s]
    clip = d.speed_max
    return dataclasses.replace(model, state_bounds=(("v_x", -clip, clip), ("v_y", -clip, clip)),
                               physical_bounds=(("v_x", -reach, reach), ("v_y", -reach, reach)))


def _specialise_car(model: SystemModel, limits: CarLimits) -> SystemModel:
    """Car limits into the model (CarNav: speed range, ω and accelerations; highway: speed range
    and the turn rate per speed). The 3D Dubins speed is half the top speed (CarNav: 1 m/s), the
    cruise speed of a cautious policy."""
    import dataclasses

    v_min, v_max = limits.speed_min, limits.speed_max
    w_max = limits.turn_rate_max
    if w_max is None and limits.turn_rate_per_speed is not None:
        w_max = limits.turn_rate_per_speed * 0.5 * v_max
    if model.name == "dubins3d":
        model = model.with_params(v=0.5 * v_max)
        if w_max is not None:
            model = dataclasses.replace(model, control_bounds=((-w_max, w_max),))
    elif model.name == "kinematic_car3d":
        kappa = limits.turn_rate_per_speed  # [rad/m] = the tightest curvature
        if kappa is None and w_max is not None and v_max:
            kappa = w_max / v_max
        cb = list(model.control_bounds)
        cb[0] = (v_min, v_max)
        if kappa is not None:
            cb[1] = (-kappa, kappa)
        model = dataclasses.replace(model, control_bounds=tuple(cb))
    elif model.name == "ext_dubins5d":
        bounds = dict((n, (lo, hi)) for n, lo, hi in model.state_bounds)
        bounds["v"] = (v_min, v_max)
        if w_max is not None:
            bounds["omega"] = (-w_max, w_max)
        a, al = limits.accel_max, limits.turn_accel_max
        cb = list(model.control_bounds)
        if a is not None:
            cb[0] = (-a, a)
        if al is not None:
            cb[1] = (-al, al)
        model = dataclasses.replace(model, state_bounds=tuple((n, lo, hi) for n, (lo, hi) in bounds.items()),
                                    control_bounds=tuple(cb))
    return model


def select_model(
    task: TaskSpec, name: str | None = None, model_params: dict[str, float] | None = None
) -> ModelChoice:
    """Pick the OC model for ``task`` (paper §III-B); ``name`` forces one (still checked)."""
    candidates = CANDIDATES.get(task.robot_type, ())
    if not candidates:
        raise ConfigError(f"no OC model for robot type {task.robot_type!r}; known types: {', '.join(CANDIDATES)}")
    checks = tuple(check_model(MODELS[c], task) for c in candidates)
    if name is None or name == "auto":
        passing = [MODELS[c.model] for c in checks if c.passes]
        if not passing:
            why = " | ".join(f"{c.model}: {c.reason(task)}" for c in checks)
            raise ConfigError(f"no OC model passes the selection criteria for {task.env_id}: {why}")
        chosen = min(passing, key=lambda m: (m.n_states, candidates.index(m.name)))
    else:
        if name not in MODELS:
            raise ConfigError(f"model: unknown OC model {name!r}; valid: auto, {', '.join(MODELS)}")
        if name not in candidates:
            raise ConfigError(
                f"model: {name!r} is not a {task.robot_type} model (paper Table I); "
                f"candidates for {task.robot_type}: {', '.join(candidates)}"
            )
        check = next(c for c in checks if c.model == name)
        if check.criterion1_missing or check.criterion2_missing:  # criterion 3 only steers the automatic choice
            raise ConfigError(f"model: {name!r} refused for {task.env_id}: {check.reason(task)}")
        chosen = MODELS[name]
    chosen = specialise(chosen, task, dict(model_params or {}))
    obs_indices = tuple(task.index_of(n) for n in chosen.state_names)
    pos = (chosen.state_names.index(task.position_names[0]), chosen.state_names.index(task.position_names[1]))
    return ModelChoice(chosen, obs_indices, pos, checks)
