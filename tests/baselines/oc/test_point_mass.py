"""The OC point-mass model (PointMaze's ball) on a hand-made maze-like TaskSpec: its equations,
its selection and constants from the TaskSpec, the MPC's wall keep-outs, the path guess's
velocities, and one solve that reaches the goal without touching a wall."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pgbaselines.baselines.oc.config import OCConfig, resolve_solver
from pgbaselines.baselines.oc.dataset import GOAL, label_trajectory
from pgbaselines.baselines.oc.guess import GeodesicField, path_guess
from pgbaselines.baselines.oc.models import MODELS
from pgbaselines.baselines.oc.problem import problem_from_task
from pgbaselines.baselines.oc.selection import select_model
from pgbaselines.baselines.oc.solve import OCSolver
from pgbaselines.envs.task_spec import (
    OUTCOME_COLLISION,
    Box,
    Disc,
    PointMassParams,
    StartRegion,
    StateComponent,
    TaskSpec,
)

MASS = 4.0 / 3.0 * math.pi * 0.1**3 * 1000.0  # [kg]


def u_maze(**dynamics: float) -> TaskSpec:
    """PointMaze_UMaze's geometry and ball, written by hand (flat layout: state at indices 4–7)."""
    params = dict(mass=MASS, damping=1.0, gear=100.0, speed_max=5.0, physics_dt=0.01) | dynamics
    comps = tuple(StateComponent(n, 4 + k, u) for k, (n, u) in enumerate(
        (("x", "m"), ("y", "m"), ("v_x", "m/s"), ("v_y", "m/s"))))
    return TaskSpec(env_id="UMazeLike-v0", robot_type="point_mass", state_components=comps,
                    position_names=("x", "y"), map_bounds=((-1.5, 1.5), (-1.5, 1.5)),
                    obstacles=(Box((-1.0, 0.0), (0.5, 0.5)), Box((0.0, 0.0), (0.5, 0.5))),
                    collision_margin=0.1, collision_shape="round",
                    start=StartRegion((-1.0, -1.0), (0.25, 0.25), (("v_x", 0.0, 0.0), ("v_y", 0.0, 0.0))),
                    goal=Disc((-1.0, 1.0), 0.45), goal_reward=1.0, collision_reward=0.0, dt=0.01,
                    n_rays=0, ray_first_index=0, observation_size=8, dynamics=PointMassParams(**params))


def test_the_right_hand_side_is_the_damped_double_integrator() -> None:
    model = MODELS["point_mass4d"].with_params(mass=2.0, damping=0.5, gear=10.0)
    # ẋ = v, v̇ = (gear·u − c·v)/m: (10·0.5 − 0.5·2)/2 = 2, (10·0 + 0.5·1)/2 = 0.25
    np.testing.assert_allclose(model.f(np.array([0.3, -0.2, 2.0, -1.0]), np.array([0.5, 0.0])),
                               [2.0, -1.0, 2.0, 0.25])


def test_selection_picks_it_with_the_taskspec_constants() -> None:
    choice = select_model(u_maze(mass=3.0, damping=2.0, gear=50.0))
    model = choice.model
    assert model.name == "point_mass4d" and choice.obs_indices == (4, 5, 6, 7)
    assert (model.param("mass"), model.param("damping"), model.param("gear")) == (3.0, 2.0, 50.0)
    assert model.state_bounds == (("v_x", -5.0, 5.0), ("v_y", -5.0, 5.0))  # the env's speed clip
    reach = 5.0 + 50.0 * 0.01 / 3.0  # the clip, then one physics step of full force [m/s]
    assert model.physical_bounds == (("v_x", -reach, reach), ("v_y", -reach, reach))


def test_the_solver_defaults_and_the_keep_out_checks() -> None:
    oc = resolve_solver(OCConfig(), "point_mass4d")
    assert (oc.dt, oc.horizon, oc.retries, oc.obstacle_checks) == (0.05, 80, 1, 2)
    assert resolve_solver(OCConfig(obstacle_checks=3), "point_mass4d").obstacle_checks == 3
    assert resolve_solver(OCConfig(), "dubins3d").obstacle_checks == 0  # the other models keep the 0.3 m rule


def test_the_walls_inflated_by_the_ball_radius_lie_inside_the_keep_outs() -> None:
    task = u_maze()
    spec = problem_from_task(select_model(task), task, OCConfig())
    assert len(spec.obstacles) == 2 and spec.obstacle_checks == 2
    rng = np.random.default_rng(0)
    p = rng.uniform(-1.5, 1.5, size=(20_000, 2))
    in_zone = np.array([b.distance(p) < task.collision_margin for b in task.obstacles]).any(axis=0)
    kept_out = np.array([ob.contains(p) for ob in spec.obstacles]).any(axis=0)
    assert in_zone.sum() > 1000 and np.all(kept_out[in_zone])


def test_the_path_guess_sets_both_velocities() -> None:
    task = u_maze()
    spec = problem_from_task(select_model(task), task, resolve_solver(OCConfig(), "point_mass4d"))
    X, _ = path_guess(spec, GeodesicField(spec), np.array([-1.0, -1.0, 0.0, 0.0]))
    dt = spec.dt
    np.testing.assert_allclose(X[1:, 2], np.diff(X[:, 0]) / dt, atol=1e-9)
    np.testing.assert_allclose(X[1:, 3], np.diff(X[:, 1]) / dt, atol=1e-9)
    assert np.abs(X[:, 3]).max() > 0.3  # the path climbs the U's right arm: v_y is not left at 0


def test_one_mpc_solve_goes_round_the_wall_to_the_goal() -> None:
    task = u_maze()
    oc = resolve_solver(OCConfig(), "point_mass4d")
    spec = problem_from_task(select_model(task), task, oc)
    sol = OCSolver(spec, oc).solve(np.array([-1.0, -1.0, 0.0, 0.0]), guess=0)
    assert sol.success
    label, end, reward = label_trajectory(task, sol.states[:, :2], substeps=5)
    assert label == GOAL and reward == 1.0
    assert sol.states[:end + 1, 0].max() > 0.6  # it went round the right end of the wall
    assert not np.any(task.classify(sol.states[: end + 1, :2]) == OUTCOME_COLLISION)
    assert np.all(np.abs(sol.states[:, 2:]) <= 5.0 + 1e-6) and np.all(np.abs(sol.controls) <= 1.0 + 1e-6)


@pytest.mark.parametrize("bad", [dict(mass=0.0), dict(damping=-1.0), dict(frame_skip=0)])
def test_bad_point_mass_constants_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError, match="PointMassParams"):
        u_maze(**bad)
