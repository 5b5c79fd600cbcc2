"""QuadTrap-v1: a planar quadrotor that must climb around obstacles to a goal, past a trap.

The paper's second task (paper §IV-E), simulated in numpy instead of ROS. The physics
and the rangefinder live in ``QuadTrapCore`` (N copies at once); ``QuadTrapEnv`` is that core
with N = 1, and ``pgbaselines.envs.vec.BatchedVecEnv`` runs it with N copies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pgbaselines.core.config_tools import ConfigError, doc_field

from .base import (
    BatchCore,
    StepResult,
    TaskEnv,
    common_config_problems,
    common_task_spec_fields,
    start_region_problems,
    wrap_angle,
)
from .outcomes import OUTCOME_COLLISION
from .task_spec import Box, QuadrotorParams, StartRegion, TaskSpec

QUAD_TRAP_ID = "pgbaselines/QuadTrap-v1"
_POS_SLACK = 1.0  # [m] observation bounds beyond the map (positions are clipped there in the obs)


@dataclass(frozen=True)
class QuadTrapConfig:
    """Every number of the quadrotor task (units and sources in the field docs, the calibrated
    choices in ``QuadTrapEnv``'s docstring); build with ``build_config``."""

    map_bounds: tuple[tuple[float, float], tuple[float, float]] = doc_field(
        ((-5.0, 5.0), (0.0, 10.0)), "[m] (x range, z range) of the map")
    obstacles: tuple[tuple[float, float, float, float], ...] = doc_field((
        (-2.0, 5.0, 0.75, 0.75), (1.0, 8.5, 0.75, 0.5), (3.75, 5.0, 1.5, 0.75), (0.0, 1.0, 0.25, 1.0),
    ), "[m] (centre x, centre z, half width, half height)")  # fmt: skip
    inflation: float = doc_field(0.55, "[m] collision margin around obstacles, walls, ground and ceiling")
    # calibrated (see the class doc): under the gap left of the big obstacle, 0.1 m right of
    # the pillar's margin; the authors' (3.75, 2.0) ± 0.5 under the big obstacle lets no initial
    # policy reach the goal
    start_center: tuple[float, float] = doc_field((1.2, 2.0), "[m] centre of the start region (x, z)")
    start_half_extent: float = doc_field(0.3, "[m] start uniform in centre ± this per axis; at rest")
    goal_center: tuple[float, float] = doc_field((4.0, 9.0), "[m] centre of the goal disc (x, z)")
    goal_radius: float = doc_field(1.0, "[m] radius of the goal disc")
    # [m] calibrated: the space under the big obstacle right of the start, from the floor
    # to 0.45 m under the obstacle's margin: x ∈ [2.25, 4.45], z ∈ [0.25, 3.25]
    trap_center: tuple[float, float] = doc_field((3.35, 1.75), "[m] centre of the trap region (x, z)")
    trap_half_extents: tuple[float, float] = doc_field((1.1, 1.5), "[m] its half width and half height")
    mass: float = doc_field(1.25, "m [kg]")
    arm: float = doc_field(0.3, "l [m]")
    inertia: float = doc_field(0.125, "I_yy [kg m²]")
    drag_v: float = doc_field(0.25, "C_D^v [kg/s]")
    drag_psi: float = doc_field(0.02255, "C_D^ψ [kg m²/s]")
    gravity: float = doc_field(9.81, "g [m/s²]")
    # [N] per rotor at action −1 / +1: the appendix's MPC range [5, 11] (calibrated among the
    # authors' three: env [7, 10], value iteration [7, 12]); the only one whose minimum (10 N in
    # all < m g = 12.26 N) lets the level robot fall. Hover m g / 2 = 6.13 N is action −0.62
    thrust_min: float = doc_field(5.0, "[N] rotor thrust at action −1")
    thrust_max: float = doc_field(11.0, "[N] rotor thrust at action +1")
    # the authors' env ends an episode when the pitch leaves ±1.4 rad (a turned-over
    # quadrotor); here that is a crash (collision outcome, ``collision_reward``). None = off
    turnover_angle: float | None = doc_field(1.4, "[rad] |pitch| beyond which the quadrotor crashes; None = off")
    start_pitch_spread: float = doc_field(0.1, "[rad] start pitch uniform in ±this (the authors' env: ±0.1)")
    dt: float = doc_field(0.05, "[s] control period (20 Hz)")
    motor_time_constant: float = doc_field(0.0, "[s] first-order rotor lag; 0 = off (thrust = command)")
    accel_noise_std: float = doc_field(0.0, "[m/s²] additive Gaussian noise on dv_x/dt and dv_z/dt; 0 = off")
    angular_accel_noise_std: float = doc_field(0.0, "[rad/s²] additive Gaussian noise on dω/dt; 0 = off")
    n_rays: int = doc_field(8, "lidar rays, evenly spaced, ray 0 along the body's x axis")
    ray_max_range: float = doc_field(5.0, "[m] half the map height")
    goal_reward: float = doc_field(1000.0, "reward of reaching the goal (ends the episode)")
    collision_reward: float = doc_field(-400.0, "reward of a collision or turnover (ends the episode)")
    trap_reward: float = doc_field(100.0, "reward of entering the trap (ends the episode)")
    timeout_penalty: float = doc_field(0.0, "reward added on the timeout step (≤ 0)")
    max_episode_steps: int = doc_field(400, "time limit [steps] = 20 s")

    def __post_init__(self) -> None:
        problems = []
        for name in ("inflation", "goal_radius", "mass", "arm", "inertia", "drag_v", "drag_psi", "dt",
                     "ray_max_range", "start_half_extent"):
            if getattr(self, name) <= 0.0:
                problems.append(f"{name} must be > 0")
        if min(self.trap_half_extents) <= 0.0:
            problems.append("trap_half_extents must be > 0")
        if min(self.motor_time_constant, self.accel_noise_std, self.angular_accel_noise_std) < 0.0:
            problems.append("motor_time_constant and the noise levels must be ≥ 0")
        if not 0.0 <= self.thrust_min < self.thrust_max:
            problems.append("0 ≤ thrust_min < thrust_max is needed [N per rotor]")
        elif not 0.5 * self.mass * self.gravity < self.thrust_max:
            problems.append("thrust_max > m·g/2 is needed (the robot must be able to climb)")
        if self.turnover_angle is not None and not 0.0 < self.turnover_angle < math.pi:
            problems.append("turnover_angle must be in (0, π) rad or None (off)")
        if not 0.0 <= self.start_pitch_spread < 0.5:
            problems.append("start_pitch_spread must be in [0, 0.5) rad")
        problems += common_config_problems(self)
        if not problems:
            problems = start_region_problems(quad_task_spec(self))
        if problems:
            raise ConfigError(f"QuadTrapConfig: {problems[0]}")

    @property
    def speed_bound(self) -> float:
        """[m/s] no speed exceeds this from rest: drag balances full thrust plus gravity."""
        return (2.0 * self.thrust_max + self.mass * self.gravity) / self.drag_v

    @property
    def rate_bound(self) -> float:
        """[rad/s] no turn rate exceeds this: rotational drag balances the largest torque."""
        return self.arm * (self.thrust_max - self.thrust_min) / self.drag_psi


def quad_task_spec(cfg: QuadTrapConfig, env_id: str = QUAD_TRAP_ID) -> TaskSpec:
    """The RL info of the quadrotor task (paper §III-A) for a config."""
    names = (("x", "m", "horizontal position"), ("v_x", "m/s", "horizontal velocity"),
             ("z", "m", "height"), ("v_z", "m/s", "vertical velocity"),
             ("psi", "rad", "pitch, wrapped to [−π, π); > 0 tilts the thrust towards +x"),
             ("omega", "rad/s", "pitch rate"))
    return TaskSpec(
        env_id=env_id,
        robot_type="quadrotor",
        position_names=("x", "z"),
        obstacles=tuple(Box((cx, cz), (hw, hh)) for cx, cz, hw, hh in cfg.obstacles),
        collision_margin=cfg.inflation,
        collision_shape="box",
        start=StartRegion(cfg.start_center, (cfg.start_half_extent, cfg.start_half_extent),
                          others=(("v_x", 0.0, 0.0), ("v_z", 0.0, 0.0),
                                  ("psi", -cfg.start_pitch_spread, cfg.start_pitch_spread), ("omega", 0.0, 0.0))),
        **common_task_spec_fields(cfg, names),
        trap=Box(cfg.trap_center, cfg.trap_half_extents),
        trap_reward=cfg.trap_reward,
        dynamics=QuadrotorParams(mass=cfg.mass, arm=cfg.arm, inertia_yy=cfg.inertia, drag_v=cfg.drag_v,
                                 drag_psi=cfg.drag_psi, gravity=cfg.gravity, thrust_min=cfg.thrust_min,
                                 thrust_max=cfg.thrust_max, motor_time_constant=cfg.motor_time_constant),
        # body-fixed rangefinder: ray k at body angle 45°·k from the body x axis towards the
        # thrust axis; in the world (x, z) plane that is the angle 45°·k − ψ
        ray_heading_index=4,
        ray_heading_sign=-1,
    )


class QuadTrapCore(BatchCore[QuadTrapConfig]):
    """The paper's 6D planar quadrotor, forward Euler, plus optional rotor lag and process noise.

    State rows: x [m], v_x [m/s], z [m], v_z [m/s], ψ [rad], ω [rad/s], then the actual rotor
    thrusts F1, F2 [N] (hidden; equal to the command when the lag is off).
    """

    state_names = ("x", "v_x", "z", "v_z", "psi", "omega")

    def __init__(self, config: QuadTrapConfig) -> None:
        super().__init__(config)
        c = config
        self.spec = quad_task_spec(c)
        # a start "at rest" means the rotors hold hover, or the nearest thrust the range allows
        hover = min(max(0.5 * c.mass * c.gravity, c.thrust_min), c.thrust_max)  # [N] per rotor
        self.hidden_defaults = (hover, hover)
        (x_lo, x_hi), (z_lo, z_hi) = c.map_bounds
        s, vb, wb = _POS_SLACK, c.speed_bound, c.rate_bound
        low = [x_lo - s, -vb, z_lo - s, -vb, -math.pi, -wb] + [0.0] * c.n_rays
        high = [x_hi + s, vb, z_hi + s, vb, math.pi, wb] + [c.ray_max_range] * c.n_rays
        self.obs_low = np.asarray(low, dtype=np.float32).astype(np.float64)
        self.obs_high = np.asarray(high, dtype=np.float32).astype(np.float64)
        # exact discretisation of dF/dt = (F_cmd − F)/τ over one step; 1 = no lag
        self._lag_gain = 1.0 - math.exp(-c.dt / c.motor_time_constant) if c.motor_time_constant > 0 else 1.0
        self.noise_enabled = c.accel_noise_std > 0.0 or c.angular_accel_noise_std > 0.0

    def thrusts(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commanded rotor thrusts [N] (F1, F2) of actions (N, 2) in [−1, 1], linear map."""
        c = self.config
        scale = 0.5 * (c.thrust_max - c.thrust_min)  # [N] per unit of action
        mid = c.thrust_min + scale  # [N] at action 0
        return actions[:, 0] * scale + mid, actions[:, 1] * scale + mid

    def draw_noise(self, rngs: Sequence[np.random.Generator]) -> np.ndarray | None:
        if not self.noise_enabled:
            return None
        # one draw per copy from its own generator keeps batched == N single envs
        return np.stack([rng.standard_normal(3) for rng in rngs], axis=1)  # (3, N)

    def integrate(self, state: np.ndarray, actions: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        c = self.config
        x, vx, z, vz, psi, om, f1_old, f2_old = state
        f1, f2 = self.thrusts(actions)
        if self._lag_gain != 1.0:
            # the step uses the thrust reached at its end, so τ → 0 recovers the lag-free model
            f1 = f1_old + self._lag_gain * (f1 - f1_old)
            f2 = f2_old + self._lag_gain * (f2 - f2_old)
        # the paper's equation with its terms grouped: −C/m·v + (F1 + F2)/m·(sin ψ | cos ψ) (− g),
        # −C_ψ/I·ω + l/I·(F1 − F2)
        thrust_acc = (f1 + f2) / c.mass  # [m/s²] along the thrust axis
        ax = thrust_acc * np.sin(psi) - (c.drag_v / c.mass) * vx  # [m/s²] row 2
        az = thrust_acc * np.cos(psi) - (c.drag_v / c.mass) * vz - c.gravity  # row 4
        aw = (c.arm / c.inertia) * (f1 - f2) - (c.drag_psi / c.inertia) * om  # [rad/s²] row 6
        if noise is not None:
            ax += c.accel_noise_std * noise[0]
            az += c.accel_noise_std * noise[1]
            aw += c.angular_accel_noise_std * noise[2]
        out = np.empty_like(state)
        dt = c.dt
        np.add(x, dt * vx, out=out[0])  # forward Euler: every row from the old state
        np.add(vx, dt * ax, out=out[1])
        np.add(z, dt * vz, out=out[2])
        np.add(vz, dt * az, out=out[3])
        out[4] = wrap_angle(psi + dt * om)
        np.add(om, dt * aw, out=out[5])
        out[6] = f1
        out[7] = f2
        return out

    def transition(self, state: np.ndarray, actions: np.ndarray, elapsed: np.ndarray,
                   noise: np.ndarray | None) -> StepResult:
        res = super().transition(state, actions, elapsed, noise)
        limit = self.config.turnover_angle
        if limit is None:
            return res
        turned = (np.abs(res.state[4]) > limit) & ~res.terminated
        if not turned.any():
            return res
        outcome = np.where(turned, OUTCOME_COLLISION, res.outcome)
        terminated = res.terminated | turned
        timeout = res.truncated & ~terminated
        reward = self.spec.reward_of_outcome(outcome) + self.spec.timeout_reward * timeout
        return StepResult(res.state, reward, terminated, res.truncated, outcome, timeout)


class QuadTrapEnv(TaskEnv[QuadTrapConfig]):
    """## Description

    A planar quadrotor starts at rest above the floor, right of the pillar at x = 0, under the gap
    between the large obstacle (centre (3.75, 5), 3 m × 1.5 m) and the one at (−2, 5), and must
    reach a goal near the ceiling on the right (the authors' map). The way to the goal climbs
    through the gap, turns right above the big obstacle and under the obstacle at (1, 8.5), then
    rises to the goal. This is the paper's "quadrotor trap avoidance" task, with ROS replaced by
    numpy.

    **The trap** (+100, terminal) is the space under the big obstacle right of the start, from
    the floor to 0.45 m under the obstacle's margin, x ∈ [2.25, 4.45], z ∈ [0.25, 3.25]: a robot
    that tilts right, or sinks while it drifts right, is in it within about a second, so a policy
    gradient without guidance is lured by this nearby positive reward, while the goal's +1000
    needs the climb. The trap is checked before collisions.

    The open choices — thrust range, start offset, trap — were calibrated against plain PPO (the
    control arm) at the paper budget by ``pgbaselines calibrate paper-tasks`` (every candidate
    and the rule are in ``reports/calibration/``): the authors' start under the big obstacle lets
    no initial policy reach the goal under any of their three thrust ranges, and a trap on the
    floor is never found by an initial policy that climbs.

    Dynamics: the paper's 6D planar model integrated with forward Euler (``dt`` = 0.05 s),
    m = 1.25 kg, l = 0.3 m, I_yy = 0.125 kg m², C_D^v = 0.25, C_D^ψ = 0.02255, g = 9.81 m/s²:
    ``v̇_x = (−C_D^v v_x + (F1 + F2) sin ψ)/m``, ``v̇_z = (−(m g + C_D^v v_z) + (F1 + F2) cos ψ)/m``,
    ``ω̇ = (−C_D^ψ ω + l F1 − l F2)/I_yy``. Optional effects the OC model leaves out, off by default
    so that one step is exactly one Euler step of that model: rotor lag ``motor_time_constant``
    (first order, thrust state hidden from the observation) and Gaussian process noise on the
    accelerations (``accel_noise_std``, ``angular_accel_noise_std``).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: rotor thrusts F1, F2 mapped linearly to [5, 11] N each (the
    appendix's MPC range). Hover needs m g / 2 ≈ 6.13 N per rotor (action ≈ −0.62); action 0
    (16 N in all) climbs, the minimum (10 N) sinks at 1.8 m/s².

    ## Observation Space

    ``Box(low, high, (14,), float32)``:

    | index | observation | min | max | unit |
    |---|---|---|---|---|
    | 0 | x | −6 | 6 | m |
    | 1 | v_x | −145 | 145 | m/s |
    | 2 | z | −1 | 11 | m |
    | 3 | v_z | −145 | 145 | m/s |
    | 4 | ψ (pitch, wrapped) | −π | π | rad |
    | 5 | ω | −160 | 160 | rad/s |
    | 6–13 | ray k at world angle 45°·k − ψ: distance to the first box, wall, floor, ceiling | 0 | 5 | m |

    Speed and rate bounds are where drag balances the largest force and torque (not reachable in
    the room); positions leave 1 m beyond the walls and are clipped there in the observation.

    ## Rewards

    On the new position: +1000 within 1 m of (4, 9), +100 in the trap, −400 on collision, 0 else;
    optionally ``timeout_penalty`` (default 0) on the timeout step. Collision: the position lies in
    an obstacle inflated by 0.55 m as a rectangle, or within 0.55 m of a wall, the floor or the
    ceiling — ``TaskSpec.collides`` with ``collision_shape = "box"``, ``collision_margin = 0.55``.
    The map is shrunk by the same margin as the obstacles are inflated because the margin is the
    robot's footprint (0.3 m arm plus clearance): the body touches the floor when its centre is
    0.55 m above it. Priority goal > trap > collision (``TaskSpec.classify``).

    ## Starting State

    Position uniform in (1.2, 2.0) ± 0.3 m per axis, pitch uniform in ±0.1 rad (the authors'
    spread), at rest, rotors at hover thrust. ``reset(options={"state": ...})`` places the robot
    instead: a mapping of component
    names (missing ones 0) or the 6 values (x, v_x, z, v_z, ψ, ω).

    ## Episode End

    Terminated on goal, trap or collision, and on turnover (|ψ| > ``turnover_angle`` = 1.4 rad,
    the authors' limit; counted and paid as a collision); truncated after 400 steps (20 s) by the registered
    ``max_episode_steps`` (the env truncates itself at the same step; ``info["is_timeout"]`` is true
    on it). ``info`` as for CarNav-v1: ``is_success``, ``is_collision``, ``is_trap``, ``is_timeout``,
    ``reward_goal``, ``reward_collision``, ``reward_trap``, ``reward_timeout``.

    ## Arguments

    ``gymnasium.make("pgbaselines/QuadTrap-v1", config={"motor_time_constant": 0.05})``: ``config``
    is a mapping of ``QuadTrapConfig`` fields (unknown keys raise ``ConfigError``) or a
    ``QuadTrapConfig``; the time limit is ``config["max_episode_steps"]`` (see CarNav-v1).

    ## Version History

    * v0: initial version (numpy re-implementation of the paper's ROS task; thrust [0, 12] N, start
      (3.75, 2) ± 0.5, trap on the floor under it).
    * v1: the authors' env elements (turnover crash, start pitch ± 0.1 rad) and the calibrated
      open choices: thrust [5, 11] N, start (1.2, 2.0) ± 0.3, trap under the big obstacle right of it.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}  # 1/dt
    config_class = QuadTrapConfig
    core_class = QuadTrapCore
    summary: ClassVar[str] = ("planar quadrotor climbs through a gap to a goal past a +100 trap beside the start; "
                              "8 rays; +1000 goal, −400 crash or turnover; 400 steps")
    spec_of_config = staticmethod(quad_task_spec)
