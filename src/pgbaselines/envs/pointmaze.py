"""PointMaze (Farama's gymnasium-robotics) as the suite runs it: an adapter, not a copy of the env.

The env is ``gymnasium_robotics.envs.maze.point_maze.PointMazeEnv`` exactly as installed (the
optional extra ``pgbaselines[robotics]``), made with ``gymnasium.make(env_id, **kwargs)``; the suite
only chooses options and adds standard wrappers. Facts read from the installed source
(gymnasium-robotics 1.4.2: ``envs/maze/point_maze.py``, ``maze_v4.py``, ``point.py``,
``assets/point/point.xml``):

- the ball: a sphere of radius 0.1 m and density 1000 (mass 4/3·π·0.1³·1000 = 4.189 kg) on two
  slide joints (x, y) with damping 1 N s/m, driven by motors of gear 100 (force 100·u N,
  u ∈ [−1, 1]²); MuJoCo step 0.01 s, ``frame_skip`` 1, so one env step is 0.01 s; the speed is
  clipped to ±5 m/s per axis before every step (``PointEnv._clip_velocity``). Per axis a damped
  double integrator m·v̇ = 100·u − v (the OC model ``point_mass4d``; ``tests/envs/test_pointmaze.py``
  identifies it from the env's own steps). The constants of the TaskSpec are read from the
  compiled MuJoCo model, not written here (the speed clip is a literal of the source).
- the maze: each map cell is 1 m; a ``1`` is a 1 m wall box (soft MuJoCo contacts: the ball stops
  at the wall, nothing else happens). Sparse reward 1 when the ball is within 0.45 m of the goal,
  ``info["success"]`` the same test; goal and start are a cell's centre plus U(±0.25 m) per axis.
- the registered time limits: 300 steps (UMaze, Open), 600 (Medium), 800 (Large).

The suite's options (``PointMazeConfig``, recorded in every trial's config): one fixed start cell
and one fixed goal cell (written into the registered maze map as ``"r"`` and ``"g"``, the env's own
encoding, so the TaskSpec describes one task; the env's default draws both from all free cells), and
``continuing_task = False`` so that an episode ends at the goal (the env's default ``True`` moves
the goal and never ends), the sparse-terminal-reward shape of the suite's own tasks.

Observation: ``gymnasium.wrappers.FlattenObservation`` of the Dict, in the Dict space's key order
(gymnasium sorts the keys): ``achieved_goal`` (x, y) at 0–1, ``desired_goal`` at 2–3,
``observation`` (x, y, v_x, v_y) at 4–7, cast to float32 (``TransformObservation``) as the suite's own
envs observe (the env gives float64; the baselines' networks are float32). The TaskSpec's state
components point into that layout (computed from the space, checked by the tests).

Outcomes (``PointMazeTask`` adds the suite's ``info`` flags): **success** = the env's own
``info["success"]`` on the step that ends the episode; **timeout** = the time limit without it;
**collision** never: the env has no crash, so a wall contact is not an outcome and
``collision_rate`` is 0 on PointMaze by construction. Each step's ``info["wall_contact"]`` says
whether MuJoCo has a contact between the ball and a wall box (its own collision test, 2 mm margin),
and ``info["wall_contact_steps"]`` counts such steps in the episode so far (the key names are
``envs/outcomes.py``'s; the random-policy probe reports the share of episodes with a contact and the
contact steps per episode from them). For the OC baseline the
TaskSpec still lists the walls (interior wall cells as boxes, the map = the border walls' inner
faces, the ball's radius as margin) with ``collision_reward = 0``: the MPC keeps out of them and
V_oc is the env's reward (0) there.
"""

from __future__ import annotations

import contextlib
import functools
import io
import sys
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from pgbaselines.core.config_tools import ConfigError, doc_field

from .adapters import EnvAdapter
from .outcomes import EPISODE_OUTCOMES, SUCCESS, TIMEOUT, WALL_CONTACT_KEY, WALL_CONTACT_STEPS_KEY
from .task_spec import Box, Disc, PointMassParams, StartRegion, StateComponent, TaskSpec

SPEED_CLIP = 5.0  # [m/s] per axis, PointEnv._clip_velocity in gymnasium_robotics/envs/maze/point.py
SUCCESS_RADIUS = 0.45  # [m] MazeEnv.compute_reward / compute_terminated, and info["success"]
POSITION_NOISE = 0.25  # [m] MazeEnv's position_noise_range × maze_size_scaling (1 for PointMaze)
REQUIRES = ("gymnasium_robotics", "mujoco")
INSTALL_HINT = "pip install 'pgbaselines[robotics]'"
_STATE = (("x", "m", "ball centre"), ("y", "m", "ball centre"), ("v_x", "m/s", "ball velocity"),
          ("v_y", "m/s", "ball velocity"))


@dataclass(frozen=True)
class PointMazeConfig:
    """The options the suite sets on a PointMaze id (every other env argument stays at its default)."""

    env_id: ClassVar[str] = "PointMaze_UMaze-v3"
    reset_cell: tuple[int, int] = doc_field((3, 1), "(row, column) of the start cell; the env adds U(±0.25 m) per axis")
    goal_cell: tuple[int, int] = doc_field((1, 1), "(row, column) of the goal cell; the env adds U(±0.25 m) per axis")
    continuing_task: bool = doc_field(False, "the env's own default True never ends an episode at the goal")
    max_episode_steps: int = doc_field(300, "the registered TimeLimit of the id")

    def __post_init__(self) -> None:
        if self.max_episode_steps < 1:
            raise ConfigError(f"max_episode_steps: must be ≥ 1, got {self.max_episode_steps}")
        if tuple(self.reset_cell) == tuple(self.goal_cell):
            raise ConfigError(f"reset_cell and goal_cell must differ, both are {tuple(self.goal_cell)}")
        maze = registered_map(self.env_id)
        if maze is None:
            return  # gymnasium-robotics absent: the adapter refuses to build, saying so
        for name in ("reset_cell", "goal_cell"):
            cell = tuple(getattr(self, name))
            free = [(i, j) for i, row in enumerate(maze) for j, c in enumerate(row) if c != 1]
            if len(cell) != 2 or cell not in free:
                raise ConfigError(f"{name}: {cell} is not a free cell of {self.env_id}'s maze; free cells "
                                  f"(row, column): {', '.join(map(str, free))}")


@dataclass(frozen=True)
class PointMazeMediumConfig(PointMazeConfig):
    """``PointMazeConfig`` with PointMaze_Medium's defaults: opposite corners, 600 steps."""

    env_id: ClassVar[str] = "PointMaze_Medium-v3"
    reset_cell: tuple[int, int] = doc_field((1, 1), "(row, column) of the start cell; the env adds U(±0.25 m) per axis")
    goal_cell: tuple[int, int] = doc_field((6, 6), "(row, column) of the goal cell; the env adds U(±0.25 m) per axis")
    max_episode_steps: int = doc_field(600, "the registered TimeLimit of the id")


# Printed to stderr by gymnasium-robotics 1.4.2's import (through farama-notifications) on every
# fresh process: a notice about the Adroit hand envs' rewards, which the suite never makes. It would
# otherwise open the output of every command that lists or builds PointMaze.
_UNRELATED_IMPORT_NOTICE = "AdroitHandRelocateDense-v1"


@functools.cache
def _import_robotics() -> bool:
    """Import gymnasium-robotics (it registers the ids) without its Adroit notice; anything else
    it prints passes through. False when it is not installed."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            import gymnasium_robotics  # noqa: F401
    except ImportError:
        return False
    finally:
        kept = [line for line in captured.getvalue().splitlines(keepends=True)
                if not line.startswith(_UNRELATED_IMPORT_NOTICE)]
        sys.stderr.write("".join(kept))
    return True


def registered_map(env_id: str) -> list[list[Any]] | None:
    """The maze map of the registered id (None without gymnasium-robotics)."""
    if not _import_robotics():
        return None
    return [list(row) for row in gym.spec(env_id).kwargs["maze_map"]]


def env_kwargs(cfg: PointMazeConfig) -> dict[str, Any]:
    """The keyword arguments of ``gymnasium.make``: the registered map with the start cell marked
    ``"r"`` and the goal cell ``"g"`` (the env then draws only those), and ``continuing_task``."""
    maze = registered_map(cfg.env_id)
    assert maze is not None
    (ri, rj), (gi, gj) = cfg.reset_cell, cfg.goal_cell
    maze = [[0 if c != 1 else 1 for c in row] for row in maze]
    maze[ri][rj], maze[gi][gj] = "r", "g"
    return {"maze_map": maze, "continuing_task": cfg.continuing_task}


class PointMazeTask(gym.Wrapper):
    """Adds the suite's outcome flags and the wall contacts to ``info`` (module doc) and carries the
    TaskSpec; observations, rewards and episode ends pass through unchanged."""

    def __init__(self, env: gym.Env, task_spec: TaskSpec, config: PointMazeConfig) -> None:
        super().__init__(env)
        self.task_spec = task_spec
        self.config = config
        point = env.unwrapped.point_env  # type: ignore[attr-defined]
        self._data = point.data
        model = point.model
        self._ball = model.geom("particle_geom").id
        self._walls = frozenset(g for g in range(model.ngeom) if model.geom(g).name.startswith("block_"))
        self._contact_steps = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._contact_steps = 0
        return self.env.reset(**kwargs)

    def wall_contact(self) -> bool:
        """MuJoCo has a contact between the ball and a wall box now."""
        # a plain loop: there are one or two contacts (the floor, a wall), and numpy per call costs more
        ball, walls = self._ball, self._walls
        for g1, g2 in self._data.contact.geom[: self._data.ncon].tolist():
            if (g1 == ball and g2 in walls) or (g2 == ball and g1 in walls):
                return True
        return False

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        contact = self.wall_contact()
        self._contact_steps += contact
        ended = bool(terminated or truncated)
        success = ended and bool(info.get("success", False))
        hits = {SUCCESS: success, TIMEOUT: bool(truncated) and not success}  # never a trap or a collision
        info = dict(info)
        for o in EPISODE_OUTCOMES:  # the suite's outcome keys (envs/outcomes.py)
            info[o.info_key] = hits.get(o, False)
            info[o.reward_key] = float(reward) if o is SUCCESS and success else 0.0
        info |= {WALL_CONTACT_KEY: contact, WALL_CONTACT_STEPS_KEY: self._contact_steps}
        return obs, reward, terminated, truncated, info


def _raw_env(cfg: PointMazeConfig) -> gym.Env:
    return gym.make(cfg.env_id, max_episode_steps=cfg.max_episode_steps, **env_kwargs(cfg))


def build_env(cfg: PointMazeConfig) -> gym.Env:
    flat = gym.wrappers.FlattenObservation(_raw_env(cfg))
    space = gym.spaces.Box(-np.inf, np.inf, flat.observation_space.shape, np.float32)  # the env's bounds: ±inf
    env = gym.wrappers.TransformObservation(flat, lambda obs: obs.astype(np.float32), space)
    return PointMazeTask(env, task_spec_of_config(cfg), cfg)


def flat_offsets(space: gym.spaces.Dict) -> dict[str, int]:
    """Index of each Dict key's first element in ``gymnasium.spaces.flatten``'s vector."""
    out, at = {}, 0
    for key, sub in space.spaces.items():
        out[key] = at
        at += gym.spaces.flatdim(sub)
    return out


@functools.lru_cache(maxsize=16)
def task_spec_of_config(cfg: PointMazeConfig) -> TaskSpec:
    """The TaskSpec of ``cfg`` from the built env: its maze, its MuJoCo constants, its layout."""
    env = _raw_env(cfg)
    try:
        u: Any = env.unwrapped
        maze, model, point = u.maze, u.point_env.model, u.point_env
        s = maze.maze_size_scaling  # [m] per cell
        rows = maze.maze_map
        border = [(i, j) for i in range(maze.map_length) for j in range(maze.map_width)
                  if i in (0, maze.map_length - 1) or j in (0, maze.map_width - 1)]
        if any(rows[i][j] != 1 for i, j in border):
            raise ConfigError(f"{cfg.env_id}: the maze is not closed by border walls, which the TaskSpec's map assumes")
        obstacles = tuple(Box(tuple(float(v) for v in maze.cell_rowcol_to_xy(np.array([i, j]))), (0.5 * s, 0.5 * s))
                          for i in range(1, maze.map_length - 1) for j in range(1, maze.map_width - 1)
                          if rows[i][j] == 1)
        x_half, y_half = maze.x_map_center - s, maze.y_map_center - s  # the border walls' inner faces
        at = flat_offsets(u.observation_space)["observation"]
        start = tuple(float(v) for v in maze.cell_rowcol_to_xy(np.array(cfg.reset_cell)))
        goal = tuple(float(v) for v in maze.cell_rowcol_to_xy(np.array(cfg.goal_cell)))
        x_dof = model.joint("ball_x").dofadr[0]
        dynamics = PointMassParams(
            mass=float(model.body("particle").mass[0]), damping=float(model.dof_damping[x_dof]),
            gear=float(model.actuator("motor_x").gear[0]), speed_max=SPEED_CLIP,
            physics_dt=float(model.opt.timestep), frame_skip=int(point.frame_skip))
        return TaskSpec(
            env_id=cfg.env_id, robot_type="point_mass",
            state_components=tuple(StateComponent(n, at + k, unit, d) for k, (n, unit, d) in enumerate(_STATE)),
            position_names=("x", "y"), map_bounds=((-x_half, x_half), (-y_half, y_half)), obstacles=obstacles,
            collision_margin=float(model.geom("particle_geom").size[0]), collision_shape="round",
            start=StartRegion(start, (POSITION_NOISE * s, POSITION_NOISE * s), (("v_x", 0.0, 0.0), ("v_y", 0.0, 0.0))),
            goal=Disc(goal, SUCCESS_RADIUS), goal_reward=1.0, collision_reward=0.0, timeout_reward=0.0,
            dt=float(point.dt), max_episode_steps=cfg.max_episode_steps, n_rays=0, ray_first_index=0,
            observation_size=gym.spaces.flatdim(u.observation_space), dynamics=dynamics,
            extra=(("goal_noise", POSITION_NOISE * s), ("continuing_task", float(cfg.continuing_task))),
        )
    finally:
        env.close()


def _adapter(config_class: type[PointMazeConfig], summary: str) -> EnvAdapter:
    return EnvAdapter(config_class.env_id, summary, config_class, build_env, task_spec_of_config,
                      requires=REQUIRES, install_hint=INSTALL_HINT)


ADAPTERS: tuple[EnvAdapter, ...] = (
    _adapter(PointMazeConfig, "gymnasium-robotics' force-driven ball (4.19 kg, gear 100) in the 3×3 U maze, "
             "start (3,1) → goal (1,1); sparse +1 within 0.45 m, ends there; no crash (walls stop it); 300 steps"),
    _adapter(PointMazeMediumConfig, "gymnasium-robotics' force-driven ball in the 6×6 medium maze, start (1,1) → "
             "goal (6,6); sparse +1 within 0.45 m, ends there; no crash (walls stop it); 600 steps"),
)

