"""The "RL info" of a task (paper §III-A) as one typed, frozen object.

A ``TaskSpec`` is what an environment tells a baseline about itself: the robot type, which
observation components are physical state, the map, the obstacles, the start region and the
reward regions with their values. The OC baseline reads it to pick a robot system model and to
build its optimal-control problem; nothing in it is learned.

Geometry is 2D in the plane of motion: ``(x, y)`` for the car, ``(x, z)`` for the planar
quadrotor. All lengths in [m], angles in [rad], time in [s].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from .geometry import fan_angles
from .outcomes import (
    COLLISION,
    OUTCOME_COLLISION,
    OUTCOME_GOAL,
    OUTCOME_NONE,
    OUTCOME_TRAP,
    SUCCESS,
    TIMEOUT,
    TRAP,
    Outcome,
)

RobotType = Literal["car", "quadrotor", "point_mass"]


@dataclass(frozen=True)
class Box:
    """Axis-aligned rectangle given by its centre and half extents [m]."""

    center: tuple[float, float]
    half_extents: tuple[float, float]

    def inflated(self, margin: float) -> Box:
        return Box(self.center, (self.half_extents[0] + margin, self.half_extents[1] + margin))

    @property
    def lower(self) -> tuple[float, float]:
        return (self.center[0] - self.half_extents[0], self.center[1] - self.half_extents[1])

    @property
    def upper(self) -> tuple[float, float]:
        return (self.center[0] + self.half_extents[0], self.center[1] + self.half_extents[1])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance [m] from each point (..., 2) to the box (0 inside)."""
        p = np.asarray(points, dtype=np.float64)
        d = np.abs(p - np.asarray(self.center)) - np.asarray(self.half_extents)
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        d = np.abs(p - np.asarray(self.center)) - np.asarray(self.half_extents)
        return np.all(d <= 0.0, axis=-1)


@dataclass(frozen=True)
class Disc:
    """Disc given by its centre and radius [m]."""

    center: tuple[float, float]
    radius: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return np.linalg.norm(p - np.asarray(self.center), axis=-1) <= self.radius


@dataclass(frozen=True)
class StateComponent:
    """One physical state component of the observation vector."""

    name: str  # e.g. "x", "theta", "v_z"
    index: int  # position in the observation vector
    unit: str  # e.g. "m", "rad", "m/s"
    description: str = ""


@dataclass(frozen=True)
class CarLimits:
    """Motion limits of a car-like robot (``robot_type = "car"``), what the OC car models read."""

    speed_min: float  # [m/s] (negative: it can reverse)
    speed_max: float  # [m/s]
    turn_rate_max: float | None = None  # [rad/s] |ω| limit of a differential drive
    turn_rate_per_speed: float | None = None  # [rad/m] |θ̇| ≤ this · |v| of a steered car
    accel_max: float | None = None  # [m/s²] |dv/dt|
    turn_accel_max: float | None = None  # [rad/s²] |dω/dt|
    steering_max: float | None = None  # [rad] front-wheel angle
    length: float | None = None  # [m] body length
    width: float | None = None  # [m] body width

    def __post_init__(self) -> None:
        if not self.speed_min < self.speed_max:
            raise ValueError(f"CarLimits: need speed_min < speed_max, got {self.speed_min}, {self.speed_max}")


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical constants of a planar quadrotor (``robot_type = "quadrotor"``, paper eq. of the
    6D model), what the OC quadrotor model reads."""

    mass: float  # [kg]
    arm: float  # [m] rotor distance from the centre
    inertia_yy: float  # [kg m²] pitch moment of inertia
    drag_v: float  # [kg/s] linear drag C_D^v
    drag_psi: float  # [kg m²/s] rotational drag C_D^ψ
    gravity: float  # [m/s²]
    thrust_min: float  # [N] per rotor
    thrust_max: float  # [N] per rotor
    motor_time_constant: float = 0.0  # [s] first-order rotor lag; 0 = none

    def __post_init__(self) -> None:
        if min(self.mass, self.arm, self.inertia_yy, self.gravity) <= 0.0 or not self.thrust_min < self.thrust_max:
            raise ValueError("QuadrotorParams: need mass, arm, inertia_yy, gravity > 0 and thrust_min < thrust_max")


@dataclass(frozen=True)
class PointMassParams:
    """Constants of a force-driven planar point mass (``robot_type = "point_mass"``): per axis
    m·v̇ = gear·u − damping·v with u ∈ [−1, 1], the speed clipped to ±``speed_max`` before each
    physics step; what the OC point-mass model reads."""

    mass: float  # [kg]
    damping: float  # [N s/m] viscous damping of each slide joint
    gear: float  # [N] force at |u| = 1
    speed_max: float  # [m/s] per-axis speed clip applied before each step
    physics_dt: float  # [s] simulator step; the env step is ``frame_skip`` of them
    frame_skip: int = 1

    def __post_init__(self) -> None:
        positive = min(self.mass, self.gear, self.speed_max, self.physics_dt) > 0.0
        if not positive or self.damping < 0.0 or self.frame_skip < 1:
            raise ValueError("PointMassParams: need mass, gear, speed_max, physics_dt > 0, damping ≥ 0, frame_skip ≥ 1")


@dataclass(frozen=True)
class StartRegion:
    """Start distribution: position uniform in ``center ± half_extents``; other named state
    components uniform in their ``(low, high)`` interval (equal bounds = fixed value)."""

    center: tuple[float, float]
    half_extents: tuple[float, float]
    others: tuple[tuple[str, float, float], ...] = ()


@dataclass(frozen=True)
class TaskSpec:
    """RL info of a sparse-reward navigation task (paper §III-A).

    ``collision_margin`` is the robot's footprint radius [m]: a position collides when its
    distance to an obstacle is below it (``collision_shape = "round"``, the car's disc
    footprint) or when it lies in the obstacle inflated by it as a rectangle
    (``collision_shape = "box"``, the quadrotor's inflated rectangles), and when it leaves the
    map shrunk by the same margin. ``classify`` evaluates exactly the env's own reward rule on
    positions; the env tests check that they agree.
    """

    env_id: str
    robot_type: RobotType
    state_components: tuple[StateComponent, ...]
    position_names: tuple[str, str]  # which components form the 2D position, e.g. ("x", "y")
    map_bounds: tuple[tuple[float, float], tuple[float, float]]  # ((lo, hi) of axis 0, of axis 1)
    obstacles: tuple[Box, ...]
    collision_margin: float
    collision_shape: Literal["round", "box"]
    start: StartRegion
    goal: Disc
    goal_reward: float
    collision_reward: float
    trap: Box | None = None
    trap_reward: float = 0.0
    timeout_reward: float = 0.0
    step_reward: float = 0.0  # reward in the intermediate area I
    dt: float = 0.1  # [s] control period of one env step
    max_episode_steps: int = 300
    # The range sensor: ``n_rays`` rays from the robot's position, read as distances [m] clipped to
    # ``ray_max_range``. Ray k points at the world angle (from the first position axis towards the
    # second) sign · heading + 2πk / n_rays [rad] (``ray_angles``), heading = observation
    # component ``ray_heading_index``.
    n_rays: int = 8
    ray_max_range: float = 5.0  # [m]
    ray_heading_index: int | None = None  # observation index of the heading [rad]; None: not declared
    ray_heading_sign: Literal[1, -1] = 1  # +1: the fan turns with the heading; −1: against it
    ray_first_index: int | None = None  # observation index of ray 0; None: right after the state components
    observation_size: int = 0
    dynamics: CarLimits | QuadrotorParams | PointMassParams | None = None  # the robot's limits or constants, typed
    extra: tuple[tuple[str, float], ...] = field(default=())  # any other env constants (name, value)

    def __post_init__(self) -> None:
        problems = []
        if self.n_rays < 0 or not self.ray_max_range > 0.0:
            problems.append("need n_rays ≥ 0 and ray_max_range > 0")
        if self.ray_heading_sign not in (1, -1):
            problems.append(f"ray_heading_sign must be 1 or -1, got {self.ray_heading_sign!r}")
        if self.ray_heading_index is not None:
            heading = [c for c in self.state_components if c.index == self.ray_heading_index]
            if not heading or heading[0].unit not in ("rad", ""):  # "": a hand-made spec without units
                problems.append(f"ray_heading_index {self.ray_heading_index} is not the index of an angle [rad] "
                                "among the state components")
        first = self.first_ray_index
        if first < 0 or any(first <= c.index < first + self.n_rays for c in self.state_components):
            problems.append(f"the rays (from index {first}) overlap the state components")
        elif self.observation_size and first + self.n_rays > self.observation_size:
            problems.append(f"the rays (indices {first}…{first + self.n_rays - 1}) do not fit in the "
                            f"observation of size {self.observation_size}")
        wanted = {"car": CarLimits, "quadrotor": QuadrotorParams, "point_mass": PointMassParams}.get(self.robot_type)
        if self.dynamics is not None and not isinstance(self.dynamics, wanted or ()):
            problems.append(f"dynamics of a {self.robot_type} must be {getattr(wanted, '__name__', 'None')}, "
                            f"got {type(self.dynamics).__name__}")
        if problems:
            raise ValueError(f"TaskSpec {self.env_id}: {problems[0]}")

    # ---- derived look-ups -------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.state_components)

    def index_of(self, name: str) -> int:
        for c in self.state_components:
            if c.name == name:
                return c.index
        raise KeyError(f"unknown state component {name!r}; valid: {', '.join(self.state_names)}")

    @property
    def position_indices(self) -> tuple[int, int]:
        return (self.index_of(self.position_names[0]), self.index_of(self.position_names[1]))

    @property
    def first_ray_index(self) -> int:
        """Observation index of ray 0's reading (``ray_first_index``, by default right after the
        state components: the envs observe the physical state, then the rays)."""
        return len(self.state_components) if self.ray_first_index is None else self.ray_first_index

    def ray_angles(self, observations: np.ndarray) -> np.ndarray:
        """World angles [rad] (..., n_rays) of the rays at observations (..., ≥ heading index + 1):
        ``sign · heading + 2πk / n_rays`` (``geometry.fan_angles``, the fan the envs' ray caster
        uses). A state vector in observation order works too (only the heading is read)."""
        if self.ray_heading_index is None:
            raise ValueError(f"{self.env_id}'s TaskSpec declares no ray convention (ray_heading_index)")
        heading = np.asarray(observations, dtype=np.float64)[..., self.ray_heading_index]
        return fan_angles(heading, self.ray_heading_sign, self.n_rays)

    def ray_readings(self, observations: np.ndarray) -> np.ndarray:
        """The ray distances [m] (..., n_rays) of observations (..., observation_size)."""
        first = self.first_ray_index
        return np.asarray(observations)[..., first : first + self.n_rays]

    def constant(self, name: str) -> float:
        for key, value in self.extra:
            if key == name:
                return value
        raise KeyError(f"unknown constant {name!r}; valid: {', '.join(k for k, _ in self.extra)}")

    def summary(self) -> str:
        """One line of the RL info, for ``pgbaselines list``."""
        (x_lo, x_hi), (y_lo, y_hi) = self.map_bounds
        state = ", ".join(f"{c.name}@{c.index}" for c in self.state_components)
        (sx, sy), (hx, hy) = self.start.center, self.start.half_extents
        return (f"{self.robot_type}; state {state} of {self.observation_size}; map [{x_lo:g}, {x_hi:g}] × "
                f"[{y_lo:g}, {y_hi:g}] m; {len(self.obstacles)} obstacles, margin {self.collision_margin:g} m; "
                f"start ({sx:g}, {sy:g}) ± ({hx:g}, {hy:g}); goal ({self.goal.center[0]:g}, {self.goal.center[1]:g}) "
                f"r {self.goal.radius:g} ({self.goal_reward:+g}); dt {self.dt:g} s")

    # ---- the reward rule on positions ---------------------------------------------------------
    @cached_property
    def _obstacle_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres and half extents (K, 2) of the obstacles, so that ``collides`` is one numpy
        expression over all boxes (envs call it every step)."""
        centers = np.array([b.center for b in self.obstacles], dtype=np.float64).reshape(-1, 2)
        halves = np.array([b.half_extents for b in self.obstacles], dtype=np.float64).reshape(-1, 2)
        return centers, halves

    def collides(self, positions: np.ndarray) -> np.ndarray:
        """Per position: outside the map shrunk by the margin, or within the margin of an obstacle
        (``Box.distance(p) < margin`` for "round", ``Box.inflated(margin).contains(p)`` for "box",
        evaluated for all K boxes at once with the same formulas)."""
        p = np.asarray(positions, dtype=np.float64)
        (x_lo, x_hi), (y_lo, y_hi) = self.map_bounds
        m = self.collision_margin
        hit = (p[..., 0] < x_lo + m) | (p[..., 0] > x_hi - m) | (p[..., 1] < y_lo + m) | (p[..., 1] > y_hi - m)
        if self.obstacles:
            centers, halves = self._obstacle_arrays
            if self.collision_shape == "round":
                excess = np.abs(p[..., None, :] - centers) - halves  # (..., K, 2) [m]
                hit |= (np.linalg.norm(np.maximum(excess, 0.0), axis=-1) < m).any(axis=-1)
            else:
                excess = np.abs(p[..., None, :] - centers) - (halves + m)
                hit |= np.all(excess <= 0.0, axis=-1).any(axis=-1)
        return hit

    def classify(self, positions: np.ndarray) -> np.ndarray:
        """Outcome code per position (OUTCOME_*). Priority: goal, trap, collision — the goal and
        the trap are checked first so that a trap on the floor is reached before the floor."""
        p = np.asarray(positions, dtype=np.float64)
        out = np.full(p.shape[:-1], OUTCOME_NONE, dtype=np.int64)
        out[self.collides(p)] = OUTCOME_COLLISION
        if self.trap is not None:
            out[self.trap.contains(p)] = OUTCOME_TRAP
        out[self.goal.contains(p)] = OUTCOME_GOAL
        return out

    def reward_of(self, outcome: Outcome) -> float:
        """The reward [reward units] paid on the step that ends an episode with ``outcome``."""
        rewards = {SUCCESS: self.goal_reward, TRAP: self.trap_reward, COLLISION: self.collision_reward,
                   TIMEOUT: self.timeout_reward}
        return float(rewards[outcome])

    def reward_of_outcome(self, outcome: np.ndarray) -> np.ndarray:
        table = np.array([self.step_reward, self.goal_reward, self.collision_reward, self.trap_reward])
        return table[np.asarray(outcome, dtype=np.int64)]

    def reward(self, positions: np.ndarray) -> np.ndarray:
        """The task reward r(x) written in the position only (paper criterion 2)."""
        return self.reward_of_outcome(self.classify(positions))
