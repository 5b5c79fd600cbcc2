"""Model selection from RL info (paper §III-B, "Robot System Model").

Candidates come from the robot type (paper Table I); each is checked against the paper's two
criteria:

1. the OC state components are a subset of the RL state components (by name, against
   ``TaskSpec.state_components``);
2. the task reward can be written in the OC state, r(s) := r(x): the suite's rewards depend only
   on the 2D position ``TaskSpec.position_names``, so those names must be OC state components.

The default is the simplest passing candidate (fewest states; ties in Table I order): the 3D
Dubins car for cars, the 6D planar quadrotor for quadrotors. ``model = "..."`` in the config
overrides it; a model that fails a criterion is refused with a ``ConfigError`` naming the
criterion and the components.
"""

from __future__ import annotations

from dataclasses import dataclass

from pgbaselines.baselines.oc.models import MODELS, SystemModel
from pgbaselines.envs.config_tools import ConfigError
from pgbaselines.envs.task_spec import CarLimits, QuadrotorParams, TaskSpec

# Paper Table I, per robot type, in the table's order.
CANDIDATES: dict[str, tuple[str, ...]] = {
    "car": ("dubins3d", "kinematic_car3d", "ext_dubins5d", "bicycle4d"),
    "quadrotor": ("planar_quad6d", "rotation6d", "pointmass3d"),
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


@dataclass(frozen=True)
class CriterionCheck:
    model: str
    criterion1_missing: tuple[str, ...]  # OC components absent from the RL state
    criterion2_missing: tuple[str, ...]  # reward (position) components absent from the OC state

    @property
    def passes(self) -> bool:
        return not self.criterion1_missing and not self.criterion2_missing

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
    return CriterionCheck(model.name, missing1, missing2)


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
        model = dataclasses.replace(model, nominal_control=(hover, hover))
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
        if not check.passes:
            raise ConfigError(f"model: {name!r} refused for {task.env_id}: {check.reason(task)}")
        chosen = MODELS[name]
    chosen = specialise(chosen, task, dict(model_params or {}))
    obs_indices = tuple(task.index_of(n) for n in chosen.state_names)
    pos = (chosen.state_names.index(task.position_names[0]), chosen.state_names.index(task.position_names[1]))
    return ModelChoice(chosen, obs_indices, pos, checks)
