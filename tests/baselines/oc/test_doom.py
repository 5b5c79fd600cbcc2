"""The doom test (``doom.py``) on hand-built states, its analytic turnover bound by hand, the doom
head of V_oc, and the test's soundness against the env's own dynamics (no solving)."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pgbaselines.baselines.oc.doom import DoomTest, doom_test, stopping_angle, turnover_certain, turnover_time
from pgbaselines.baselines.oc.selection import select_model

QUAD = ("x", "v_x", "z", "v_z", "psi", "omega")
# the labels' OC step and discount of QuadTrap-v1 and CarNav-v1 (0.98 per 0.3 s, 0.93 per 0.6 s)
QUAD_SPEC = SimpleNamespace(dt=0.3, gamma_step=0.98)
CAR_SPEC = SimpleNamespace(dt=0.3, gamma_step=0.93**0.5)


@pytest.fixture(scope="module")
def quad_doom(quad) -> DoomTest:
    return doom_test(quad, select_model(quad).model, QUAD_SPEC)


@pytest.fixture(scope="module")
def car_doom(car) -> DoomTest:
    return doom_test(car, select_model(car).model, CAR_SPEC)


def _quad(rows):
    a = np.array(rows, dtype=float).reshape(-1, 6)
    return {n: a[:, i] for i, n in enumerate(QUAD)}


def test_quadrotor_hand_built_states(quad, quad_doom):
    ceiling = quad.map_bounds[1][1] - quad.collision_margin  # [m] the ceiling's margin line
    states = _quad([
        [-4.0, 0.0, 5.0, 0.0, 0.0, 0.0],  # at rest mid-air
        [-4.0, 0.0, ceiling - 0.1, 3.0, 0.0, 0.0],  # 3 m/s up, 0.1 m under the ceiling
        [-4.0, 0.0, ceiling - 0.1, 0.0, 0.0, 0.0],  # hovering there
        [-4.0, 0.0, 5.0, 0.0, 1.39, 10.0],  # 1.39 rad, 10 rad/s toward the turnover
        [-4.0, 0.0, 5.0, 0.0, 1.39, -2.0],  # 1.39 rad, turning back at 2 rad/s
    ])
    doomed, steps = quad_doom.check(quad, states)
    assert doomed.tolist() == [False, True, False, True, False]
    assert steps[1] == 1 and steps[3] == 1  # one env step to impact
    assert steps[0] == -1


def test_turnover_bound_by_hand():
    # QuadTrap-v1: α_max = l (F_max − F_min) / I_yy = 0.3 · (11 − 5) / 0.125 = 14.4 rad/s²
    alpha, k = 0.3 * (11.0 - 5.0) / 0.125, 0.02255 / 0.125
    assert alpha == pytest.approx(14.4)
    assert stopping_angle(10.0, alpha) == pytest.approx(100.0 / 28.8)  # ω² / (2 α_max) = 3.4722 rad
    # with rate drag k = 0.1804 /s: 10/k − (α/k²) ln(1 + 10 k/α) = 55.4324 − 442.4757 · 0.1180299 = 3.207 rad
    assert stopping_angle(10.0, alpha, k) == pytest.approx(3.207, abs=1e-3)
    # the edge, without drag: from ψ = 1.0 the 0.4 rad to 1.4 rad take ω = sqrt(2 · 14.4 · 0.4) = 3.394 rad/s
    certain = turnover_certain(np.array([1.0, 1.0, -1.0, -1.0]), np.array([3.3, 3.5, -3.5, 3.5]), alpha, 1.4)
    assert certain.tolist() == [False, True, True, False]  # ω toward the turnover on either side
    # the crossing under full counter-torque, drag-free: 1.0 + 3.5 t − 7.2 t² = 1.4 → t = 0.1477 s
    t = turnover_time(np.array([1.0]), np.array([3.5]), alpha, 0.0, 1.4)
    assert t[0] == pytest.approx((3.5 - math.sqrt(3.5**2 - 4 * 7.2 * 0.4)) / (2 * 7.2), rel=1e-6)


def test_crash_value_is_the_discounted_collision_reward(quad, quad_doom):
    # n = ⌈j · 0.05 s / 0.3 s⌉ OC steps, V = 0.98^n · (−400)
    v = quad_doom.value(quad, np.array([0, 1, 6, 7, 13]))
    np.testing.assert_allclose(v, -400.0 * 0.98 ** np.array([0, 1, 1, 2, 3]))


def test_rest_states_in_free_space_and_the_start_region_are_never_doomed(quad, car, quad_doom, car_doom):
    for task, doom, names in ((quad, quad_doom, QUAD), (car, car_doom, ("x", "y", "theta", "v", "omega"))):
        (x0, x1), (y0, y1) = task.map_bounds
        xs, ys = np.meshgrid(np.linspace(x0, x1, 81), np.linspace(y0, y1, 81))
        pts = np.stack([xs.ravel(), ys.ravel()], axis=-1)
        rng = np.random.default_rng(0)
        start = np.asarray(task.start.center) + rng.uniform(-1, 1, (400, 2)) * np.asarray(task.start.half_extents)
        pts = np.concatenate([pts, start])
        comps = {n: np.zeros(len(pts)) for n in names}
        comps[task.position_names[0]], comps[task.position_names[1]] = pts[:, 0], pts[:, 1]
        if "theta" in comps:
            comps["theta"] = rng.uniform(-math.pi, math.pi, len(pts))
        doomed, _ = doom.check(task, comps)
        assert not doomed.any()


def test_car_reads_the_speed_of_observations_and_the_model_speed_of_oc_states(car, car_doom):
    wall = car.map_bounds[1][0] + car.collision_margin  # [m] the bottom wall's margin line
    comps = {"x": np.zeros(4), "y": np.full(4, wall + 0.2), "theta": np.array([-0.5, -0.5, -0.5, 0.5]) * math.pi,
             "v": np.array([2.0, 0.0, 0.4, 2.0]), "omega": np.zeros(4)}
    doomed, _ = car_doom.check(car, comps)
    assert doomed.tolist() == [True, False, False, False]  # at 2 m/s toward it 0.2 m away; not stopped/away
    # the Dubins OC state: the model's 1 m/s that cannot change, turn rate ≤ 2 rad/s
    oc = {k: comps[k] for k in ("x", "y", "theta")}
    assert car_doom.check(car, oc, oc_state=True)[0].tolist() == [True, True, True, False]


def test_no_doomed_states_for_the_point_mass(car):
    from pgbaselines.baselines.oc.models import get_model

    maze = dataclasses.replace(car, robot_type="point_mass", dynamics=None)
    assert doom_test(maze, get_model("point_mass4d"), QUAD_SPEC) is None


def test_a_doomed_state_crashes_under_every_control_of_a_manoeuvre_family(quad, quad_doom):
    """Soundness against QuadTrap-v1's own dynamics: certified-doomed states crash (collision or
    turnover) no later than the certified step under each of 18 brake/escape manoeuvres: the 9
    constant thrust pairs, 3 level-seeking pitch controllers and 6 random action sequences."""
    from pgbaselines.envs import make_env

    rng = np.random.default_rng(1)
    n = 600
    comps = {"x": rng.uniform(-4.4, 4.4, n), "v_x": rng.normal(0, 3, n), "z": rng.uniform(0.6, 9.4, n),
             "v_z": rng.normal(0, 3, n), "psi": rng.normal(0, 0.5, n), "omega": rng.normal(0, 3, n)}
    doomed, steps = quad_doom.check(quad, comps)
    picked = np.flatnonzero(doomed)[:12]
    assert len(picked) >= 6
    levels = (-1.0, 0.0, 1.0)
    family = [np.array([a, b]) for a in levels for b in levels]  # constant thrusts
    family += [lambda o, t, d=d: np.array([-1.0, 1.0]) * (4.0 * o[4] + o[5]) + d for d in (-0.5, 0.0, 0.5)]
    sequences = rng.uniform(-1, 1, (6, 64, 2))
    family += [lambda o, t, r=r: r[t] for r in sequences]
    env = make_env("pgbaselines/QuadTrap-v1")
    try:
        for i in picked:
            for control in family:
                obs, _ = env.reset(seed=0, options={"state": {k: float(v[i]) for k, v in comps.items()}})
                for t in range(steps[i]):
                    a = control(obs, t) if callable(control) else control
                    obs, _, terminated, truncated, info = env.step(np.clip(a, -1, 1).astype(np.float32))
                    if terminated or truncated:
                        break
                assert terminated and info["is_collision"], (i, steps[i])
    finally:
        env.close()
