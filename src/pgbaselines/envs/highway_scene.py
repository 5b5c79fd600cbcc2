"""The HighwayNav-v1 scene: its config, its TaskSpec (the OC baseline's abstraction of it) and
the yard built from highway-env's own ``Road``, ``Obstacle`` and ``Landmark`` objects. The env
itself (stepping, observation, reward, rendering) is ``highway_nav.HighwayNavEnv``, which imports
this module (never the other way round).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from pgbaselines.core.config_tools import ConfigError, doc_field

from .base import common_config_problems, common_task_spec_fields, start_region_problems
from .task_spec import (
    Box,
    CarLimits,
    StartRegion,
    TaskSpec,
)

if TYPE_CHECKING:
    from highway_env.road.road import Road
    from highway_env.vehicle.objects import Landmark, Obstacle, RoadObject


HIGHWAY_NAV_ID = "pgbaselines/HighwayNav-v1"
VEHICLE_LENGTH = 5.0  # [m] highway_env Vehicle.LENGTH (checked when highway-env is imported)
VEHICLE_WIDTH = 2.0  # [m] highway_env Vehicle.WIDTH
HALF_LENGTH = VEHICLE_LENGTH / 2.0  # [m] 2.5: centre to front bumper of highway-env's car
HALF_WIDTH = VEHICLE_WIDTH / 2.0  # [m] 1.0: centre to the side
HALF_DIAGONAL = math.hypot(HALF_LENGTH, HALF_WIDTH)  # [m] ≈ 2.69: centre to a corner
POS_SLACK = 1.0  # [m] observation bounds beyond the walls (a crash stops the car before the wall)


def highway() -> SimpleNamespace:
    """highway-env's classes, imported on first use: importing highway-env imports pandas,
    pygame and all its envs, which ``import pgbaselines.envs`` should not pay for."""
    from highway_env.road.lane import LineType, StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.utils import lmap
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import Landmark, Obstacle

    if (Vehicle.LENGTH, Vehicle.WIDTH) != (VEHICLE_LENGTH, VEHICLE_WIDTH):
        raise RuntimeError(f"highway-env's Vehicle is {Vehicle.LENGTH} m × {Vehicle.WIDTH} m; HighwayNav-v1 "
                           f"assumes {VEHICLE_LENGTH} m × {VEHICLE_WIDTH} m (highway-env 1.12)")
    return SimpleNamespace(LineType=LineType, StraightLane=StraightLane, Road=Road, RoadNetwork=RoadNetwork,
                           lmap=lmap, Vehicle=Vehicle, Landmark=Landmark, Obstacle=Obstacle)


@dataclass(frozen=True)
class HighwayNavConfig:
    """Every number of the highway-env yard task; build with ``build_config`` (strict keys).

    Defaults: a 60 m × 40 m yard (highway-env's parking lot is 70 m × 42 m) with a 5 m × 14 m
    block between start and goal and one 4 m pillar on each way around it; speeds of a car park;
    highway-env's ``ContinuousAction`` ranges and the parking env's frequencies.
    """

    map_bounds: tuple[tuple[float, float], tuple[float, float]] = doc_field(
        ((-30.0, 30.0), (-20.0, 20.0)), "[m] (x range, y range) of the yard")
    obstacles: tuple[tuple[float, float, float, float], ...] = doc_field((
        (0.0, 0.0, 2.5, 7.0), (-12.0, 11.0, 2.0, 2.0), (12.0, -11.0, 2.0, 2.0),
    ), "[m] (centre x, centre y, half length along x, half width along y), axis-aligned")  # fmt: skip
    wall_thickness: float = doc_field(2.0, "[m] walls are Obstacles outside map_bounds, inner face on the bound")
    wall_segment: float = doc_field(10.0, "[m] longest wall piece (far pieces then fail highway-env's cheap pre-check)")
    broad_phase: bool = doc_field(True, "hand Road.step only the objects the car can reach this step (same results)")
    goal_center: tuple[float, float] = doc_field((22.0, 0.0), "[m] centre of the goal pad (x, y)")
    goal_half_size: float = doc_field(1.5, "[m] half side of the square goal Landmark (3 m × 3 m pad)")
    start_center: tuple[float, float] = doc_field((-22.0, 0.0), "[m] centre of the start region (x, y)")
    start_half_extents: tuple[float, float] = doc_field((2.0, 4.0), "[m] start position uniform in centre ± this")
    start_heading: tuple[float, float] = doc_field(
        (-math.pi / 6.0, math.pi / 6.0), "[rad] start heading uniform in this interval, 0 = +x")
    start_speed: tuple[float, float] = doc_field((0.0, 0.0), "[m/s] start speed uniform in this interval")
    accel_max: float = doc_field(5.0, "[m/s²] action ±1 → ±this (ContinuousAction.ACCELERATION_RANGE)")
    steering_max: float = doc_field(math.pi / 4.0, "[rad] action ±1 → ±this (ContinuousAction.STEERING_RANGE)")
    speed_min: float = doc_field(-2.0, "[m/s] Vehicle.MIN_SPEED (highway-env limits speed softly, see docstring)")
    speed_max: float = doc_field(6.0, "[m/s] Vehicle.MAX_SPEED")
    policy_frequency: int = doc_field(5, "[Hz] env steps per second (dt = 0.2 s), as highway-env's parking env")
    simulation_frequency: int = doc_field(15, "[Hz] highway-env integration steps per second (3 per env step)")
    collision_margin: float = doc_field(HALF_LENGTH, "[m] TaskSpec footprint radius, in [HALF_WIDTH, HALF_DIAGONAL]")
    n_rays: int = doc_field(8, "lidar rays, evenly spaced, ray 0 ahead")
    ray_max_range: float = doc_field(20.0, "[m] half the yard's width (40 m)")
    goal_reward: float = doc_field(1000.0, "reward of reaching the goal pad (ends the episode)")
    collision_reward: float = doc_field(-400.0, "reward of a collision (ends the episode)")
    timeout_penalty: float = doc_field(-400.0, "reward added on the timeout step (≤ 0); −400 as on CarNav-v1")
    max_episode_steps: int = doc_field(150, "time limit [steps] = 30 s at 5 Hz")

    @property
    def dt(self) -> float:
        return 1.0 / self.policy_frequency  # [s]

    @property
    def substeps(self) -> int:
        return self.simulation_frequency // self.policy_frequency

    @property
    def goal_radius(self) -> float:
        """[m] TaskSpec goal disc: the centre distance at which a car driving straight at the
        pad touches it (pad half side + half car length)."""
        return self.goal_half_size + HALF_LENGTH

    def __post_init__(self) -> None:
        problems = []
        for name in ("wall_thickness", "wall_segment", "goal_half_size", "accel_max", "steering_max",
                     "ray_max_range"):
            if getattr(self, name) <= 0.0:
                problems.append(f"{name} must be > 0")
        if not self.speed_min <= 0.0 < self.speed_max:
            problems.append("need speed_min ≤ 0 < speed_max")
        if self.steering_max >= math.pi / 2:
            problems.append("steering_max must be < π/2")
        if (self.policy_frequency < 1 or self.simulation_frequency < self.policy_frequency
                or self.simulation_frequency % self.policy_frequency):
            problems.append("simulation_frequency must be a positive multiple of policy_frequency")
        problems += common_config_problems(self)
        if not HALF_WIDTH <= self.collision_margin <= HALF_DIAGONAL:
            problems.append(f"collision_margin must lie in [{HALF_WIDTH}, {HALF_DIAGONAL:.3f}] m (car footprint)")
        if any(h <= 0.0 for *_, hx, hy in self.obstacles for h in (hx, hy)):
            problems.append("obstacle half sizes must be > 0")
        if not self.start_heading[0] <= self.start_heading[1] or not self.start_speed[0] <= self.start_speed[1]:
            problems.append("start_heading and start_speed are (low, high) intervals")
        elif not self.speed_min <= self.start_speed[0] <= self.start_speed[1] <= self.speed_max:
            problems.append("start_speed must lie within [speed_min, speed_max]")
        if not problems:
            spec = highway_task_spec(self)
            # The whole start rectangle must be free for highway-env at any heading: check it with
            # the car's half diagonal, not the TaskSpec's margin.
            problems = start_region_problems(dataclasses.replace(spec, collision_margin=HALF_DIAGONAL))
            # No position may be both "certainly at the pad" and "certainly crashed" for highway-env.
            pad = Box(self.goal_center, (self.goal_half_size, self.goal_half_size))
            (x_lo, x_hi), (y_lo, y_hi) = self.map_bounds
            to_wall = min(pad.lower[0] - x_lo, x_hi - pad.upper[0], pad.lower[1] - y_lo, y_hi - pad.upper[1])
            if to_wall < 2.0 * HALF_DIAGONAL or any(_box_gap(pad, b) < 2.0 * HALF_DIAGONAL for b in spec.obstacles):
                problems.append("goal pad must be a car's diagonal (5.4 m) clear of every obstacle and wall")
        if problems:
            raise ConfigError(f"HighwayNavConfig: {problems[0]}")


def _box_gap(a: Box, b: Box) -> float:
    """Euclidean gap [m] between two axis-aligned boxes (0 if they overlap)."""
    d = np.abs(np.subtract(a.center, b.center)) - np.add(a.half_extents, b.half_extents)
    return float(np.linalg.norm(np.maximum(d, 0.0)))


def highway_task_spec(cfg: HighwayNavConfig, env_id: str = HIGHWAY_NAV_ID) -> TaskSpec:
    """The RL info of the yard task (paper §III-A): an abstraction of highway-env's geometry."""
    names = (("x", "m", "position of the car's centre"), ("y", "m", "position of the car's centre"),
             ("theta", "rad", "heading, wrapped to [−π, π)"), ("v", "m/s", "longitudinal speed"))
    return TaskSpec(
        env_id=env_id,
        robot_type="car",
        position_names=("x", "y"),
        obstacles=tuple(Box((cx, cy), (hx, hy)) for cx, cy, hx, hy in cfg.obstacles),
        collision_margin=cfg.collision_margin,
        collision_shape="round",
        start=StartRegion(cfg.start_center, cfg.start_half_extents,
                          others=(("theta", *cfg.start_heading), ("v", *cfg.start_speed))),
        **common_task_spec_fields(cfg, names),
        dynamics=CarLimits(
            speed_min=cfg.speed_min, speed_max=cfg.speed_max, accel_max=cfg.accel_max,
            steering_max=cfg.steering_max, length=VEHICLE_LENGTH, width=VEHICLE_WIDTH,
            # |dθ/dt| ≤ this · |v| [rad/m]: highway-env's θ̇ = v sin β / (L/2), tan β = tan δ / 2
            turn_rate_per_speed=math.sin(math.atan(0.5 * math.tan(cfg.steering_max))) / HALF_LENGTH,
        ),
        ray_heading_index=2,  # rays from the car centre, ray k at θ + 2πk/R (ray 0 straight ahead)
    )  # fmt: skip


def _sized(obj: RoadObject, length: float, width: float) -> RoadObject:
    """Give a highway-env object its own footprint [m] (as highway-env's parking env does for its
    walls): LENGTH along its heading, WIDTH across, and the matching bounding-circle diagonal."""
    obj.LENGTH, obj.WIDTH = length, width
    obj.diagonal = math.hypot(length, width)
    return obj


def _wall_pieces(lo: float, hi: float, pieces: float) -> list[tuple[float, float]]:
    """(centre, length) [m] of equal pieces of at most ``pieces`` m covering [lo, hi]."""
    n = max(1, math.ceil((hi - lo) / pieces))
    step = (hi - lo) / n
    return [(lo + (k + 0.5) * step, step) for k in range(n)]


def build_road(cfg: HighwayNavConfig) -> tuple[Road, list[Obstacle], Landmark]:
    """highway-env's scene: one lane-free straight "lane" as the yard's surface (highway-env needs
    a lane to place objects on), the obstacles and wall pieces as ``Obstacle``s, the goal pad as a
    ``Landmark``. Returns the road, the obstacles (walls included) and the landmark."""
    hw = highway()
    (x_lo, x_hi), (y_lo, y_hi) = cfg.map_bounds
    net = hw.RoadNetwork()
    surface = hw.StraightLane([x_lo, 0.5 * (y_lo + y_hi)], [x_hi, 0.5 * (y_lo + y_hi)], width=y_hi - y_lo,
                              line_types=(hw.LineType.NONE, hw.LineType.NONE), speed_limit=cfg.speed_max)
    net.add_lane("yard", "yard_end", surface)
    road = hw.Road(network=net, np_random=np.random.RandomState(0), record_history=False)
    obstacles: list[Obstacle] = []
    for cx, cy, hx, hy in cfg.obstacles:
        obstacles.append(_sized(hw.Obstacle(road, [cx, cy]), 2.0 * hx, 2.0 * hy))
    t = cfg.wall_thickness
    for y in (y_lo - t / 2, y_hi + t / 2):  # bottom and top walls, corners included
        for c, length in _wall_pieces(x_lo - t, x_hi + t, cfg.wall_segment):
            obstacles.append(_sized(hw.Obstacle(road, [c, y]), length, t))
    for x in (x_lo - t / 2, x_hi + t / 2):  # left and right walls
        for c, length in _wall_pieces(y_lo, y_hi, cfg.wall_segment):
            obstacles.append(_sized(hw.Obstacle(road, [x, c], heading=math.pi / 2), length, t))
    goal = _sized(hw.Landmark(road, list(cfg.goal_center)), 2.0 * cfg.goal_half_size, 2.0 * cfg.goal_half_size)
    road.objects.extend([*obstacles, goal])
    return road, obstacles, goal
