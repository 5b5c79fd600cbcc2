"""System models: casadi and numpy agree, Jacobians match hand derivatives, env step = Euler."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from pgbaselines.baselines.oc.models import MODELS, get_model


def _jac(model, x, u):
    xs, us = ca.SX.sym("x", model.n_states), ca.SX.sym("u", model.n_controls)
    f = model.f(xs, us)
    J = ca.Function("J", [xs, us], [ca.jacobian(f, xs), ca.jacobian(f, us), f])
    A, B, fx = J(x, u)
    return np.asarray(A), np.asarray(B), np.asarray(fx).ravel()


@pytest.mark.parametrize("name", sorted(MODELS))
def test_casadi_and_numpy_agree(name):
    model = get_model(name)
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.5, 0.5, model.n_states)
    u = rng.uniform(-0.5, 0.5, model.n_controls)
    _, _, fc = _jac(model, x, u)
    np.testing.assert_allclose(model.f(x, u), fc, rtol=1e-12, atol=1e-12)
    batch = model.f(np.stack([x, x]), np.stack([u, u]))
    assert batch.shape == (2, model.n_states)
    xe = model.euler(x, u, 0.1)
    np.testing.assert_allclose(xe, x + 0.1 * fc)
    # RK4 is 4th order: against a fine Euler reference its error is far below one Euler step's
    ref = x.copy()
    for _ in range(2000):
        ref = model.euler(ref, u, 0.1 / 2000)
    assert np.max(np.abs(model.rk4(x, u, 0.1) - ref)) < 1e-4


def test_dubins_jacobian_by_hand():
    m = get_model("dubins3d")
    v = m.param("v")
    x, u = np.array([0.3, -1.0, 0.7]), np.array([0.4])
    A, B, f = _jac(m, x, u)
    th = x[2]
    np.testing.assert_allclose(f, [v * math.cos(th), v * math.sin(th), 0.4])
    np.testing.assert_allclose(A, [[0, 0, -v * math.sin(th)], [0, 0, v * math.cos(th)], [0, 0, 0]], atol=1e-14)
    np.testing.assert_allclose(B, [[0], [0], [1]])


def test_planar_quadrotor_jacobian_by_hand():
    m = get_model("planar_quad6d")
    p = dict(m.params)
    mass, g, cv, cp, iyy, arm = p["mass"], p["gravity"], p["drag_v"], p["drag_psi"], p["inertia_yy"], p["arm"]
    x = np.array([1.0, 0.5, 2.0, -0.3, 0.2, 0.1])
    u = np.array([6.0, 7.0])
    A, B, f = _jac(m, x, u)
    psi, T = x[4], u.sum()
    # paper eq. (planar quadrotor)
    np.testing.assert_allclose(f, [0.5, (-cv * 0.5 + T * math.sin(psi)) / mass, -0.3,
                                   (-(mass * g + cv * -0.3) + T * math.cos(psi)) / mass, 0.1,
                                   (-cp * 0.1 + arm * (6.0 - 7.0)) / iyy])
    A_hand = np.zeros((6, 6))
    A_hand[0, 1] = A_hand[2, 3] = A_hand[4, 5] = 1.0
    A_hand[1, 1], A_hand[1, 4] = -cv / mass, T * math.cos(psi) / mass
    A_hand[3, 3], A_hand[3, 4] = -cv / mass, -T * math.sin(psi) / mass
    A_hand[5, 5] = -cp / iyy
    np.testing.assert_allclose(A, A_hand, atol=1e-14)
    B_hand = np.zeros((6, 2))
    B_hand[1] = math.sin(psi) / mass
    B_hand[3] = math.cos(psi) / mass
    B_hand[5] = [arm / iyy, -arm / iyy]
    np.testing.assert_allclose(B, B_hand, atol=1e-14)


def test_ext_dubins_and_bicycle_by_hand():
    e = get_model("ext_dubins5d")
    A, B, f = _jac(e, np.array([0, 0, 0.5, 1.2, 0.3]), np.array([0.1, -0.2]))
    np.testing.assert_allclose(f, [1.2 * math.cos(0.5), 1.2 * math.sin(0.5), 0.3, 0.1, -0.2])
    assert A[0, 3] == pytest.approx(math.cos(0.5)) and A[2, 4] == 1.0
    b = get_model("bicycle4d")
    L = b.param("wheelbase")
    A, B, f = _jac(b, np.array([0, 0, 0.0, 0.2]), np.array([1.5, 0.1]))
    assert f[2] == pytest.approx(1.5 * math.tan(0.2) / L)
    assert A[2, 3] == pytest.approx(1.5 / (L * math.cos(0.2) ** 2))
    assert B[2, 0] == pytest.approx(math.tan(0.2) / L)


def test_quad_env_step_is_one_euler_step():
    qt = pytest.importorskip("pgbaselines.envs.quad_trap")
    from pgbaselines.baselines.oc.selection import select_model

    env = qt.QuadTrapEnv()  # defaults: rotor lag and noise off
    spec = env.task_spec
    model = select_model(spec).model
    env.reset(seed=0, options={"state": {"x": 3.7, "v_x": 0.2, "z": 2.1, "v_z": -0.1, "psi": 0.05, "omega": 0.1}})
    x0 = env.state
    action = np.array([0.3, -0.2], dtype=np.float32)
    env.step(action)
    lo, hi = spec.dynamics.thrust_min, spec.dynamics.thrust_max
    u = lo + (action.astype(np.float64) + 1.0) * 0.5 * (hi - lo)
    np.testing.assert_allclose(env.state, model.euler(x0, u, spec.dt), rtol=1e-12, atol=1e-12)


def test_car_env_kinematics_match_dubins_positions():
    cn = pytest.importorskip("pgbaselines.envs.car_nav")
    env = cn.CarNavEnv()
    env.reset(seed=0, options={"state": {"x": 0.0, "y": -3.0, "theta": 0.4, "v": 1.0, "omega": 0.5}})
    x0 = env.state
    env.step(np.zeros(2, dtype=np.float32))
    # the env's v, ω are true states; positions still move like a unicycle at (v, θ)
    step = np.hypot(*(env.state[:2] - x0[:2]))
    assert 0.5 * env.task_spec.dt * x0[3] < step < 2.0 * env.task_spec.dt * x0[3]


def test_kinematic_car_jacobians_by_hand_and_limits_from_the_highway_task():
    from pgbaselines.baselines.oc.selection import select_model
    from pgbaselines.envs import task_spec_of

    model = get_model("kinematic_car3d")
    x, u = np.array([1.0, 2.0, 0.3]), np.array([1.5, -0.2])  # θ [rad]; v [m/s], κ [1/m]
    A, B, f = _jac(model, x, u)
    v, k, th = u[0], u[1], x[2]
    np.testing.assert_allclose(f, [v * math.cos(th), v * math.sin(th), v * k])
    np.testing.assert_allclose(A, [[0, 0, -v * math.sin(th)], [0, 0, v * math.cos(th)], [0, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(B, [[math.cos(th), 0], [math.sin(th), 0], [k, v]], atol=1e-12)
    spec = task_spec_of("pgbaselines/HighwayNav-v1")
    chosen = select_model(spec, "kinematic_car3d").model
    speed, curvature = chosen.control_bounds
    assert speed == (spec.dynamics.speed_min, spec.dynamics.speed_max)
    assert curvature == pytest.approx((-spec.dynamics.turn_rate_per_speed, spec.dynamics.turn_rate_per_speed))
    # criterion 3: the Dubins car at v = 3 m/s, ω ≤ 0.179 · 3 rad/s turns on a 2 · 3 / 0.537 = 11.2 m
    # circle, more than 0.2 × the yard's 40 m side; the kinematic car (same 3 states) is next in Table I
    auto = select_model(spec)
    assert auto.model.name == "kinematic_car3d"
    dubins = next(c for c in auto.checks if c.model == "dubins3d")
    assert not dubins.passes and "11.2 m" in dubins.criterion3
    assert select_model(spec, "dubins3d").model.name == "dubins3d"  # still allowed when named
    assert select_model(task_spec_of("pgbaselines/CarNav-v1")).model.name == "dubins3d"  # 2 · 1 / 2 = 1 m ≤ 2 m


def test_the_reversing_guess_backs_up_then_follows_the_path():
    from pgbaselines.baselines.oc.guess import GeodesicField, reverse_guess
    from pgbaselines.baselines.oc.pipeline import problem_and_key, value_config
    from pgbaselines.envs import task_spec_of

    task = task_spec_of("pgbaselines/HighwayNav-v1")
    _, spec, _ = problem_and_key(task, value_config({"model": "kinematic_car3d", "dt": 0.4, "horizon": 20}))
    x0 = np.array([0.0, 0.0, 0.5])
    xs, us = reverse_guess(spec, GeodesicField(spec), x0)
    assert xs.shape == (20, 3) and us.shape == (20, 2)
    v_lo = spec.control_bounds[0][0]
    np.testing.assert_allclose(us[:5, 0], 0.5 * v_lo)  # a quarter of the horizon backwards
    step = 0.5 * v_lo * spec.dt  # [m] per OC step, negative: against the heading
    np.testing.assert_allclose(xs[4, :2], [5 * step * math.cos(0.5), 5 * step * math.sin(0.5)])
    # a constant-speed model cannot reverse: no such guess
    _, dubins, _ = problem_and_key(task, value_config({"model": "dubins3d", "horizon": 20}))
    assert reverse_guess(dubins, GeodesicField(dubins), x0) is None
