"""The fitted V_oc at small settings has the orderings of paper Fig. 4; dataset bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.baselines.oc.dataset import discounted_values, label_trajectory
from pgbaselines.baselines.oc.guess import GeodesicField
from pgbaselines.baselines.oc.pipeline import build_or_load

TINY = {"n_starts": 48, "terminal_samples": 800, "steps": 2500, "n_workers": 1, "progress": False,
        "acceptance_paths": 6}


@pytest.fixture(scope="module")
def car_build(car, tmp_path_factory):
    return build_or_load(car, {**TINY, "cache_dir": str(tmp_path_factory.mktemp("occ"))})


@pytest.fixture(scope="module")
def quad_build(quad, tmp_path_factory):
    return build_or_load(quad, {**TINY, "cache_dir": str(tmp_path_factory.mktemp("ocq"))})


def _grid(task, step=0.25):
    (x0, x1), (y0, y1) = task.map_bounds
    xs, ys = np.meshgrid(np.arange(x0 + 0.1, x1, step), np.arange(y0 + 0.1, y1, step), indexing="ij")
    return np.stack([xs.ravel(), ys.ravel()], axis=-1)


def _car_values(b, pts):
    """Mean of V_oc over 8 headings at each position."""
    vals = [b.value.of_states(np.column_stack([pts, np.full(len(pts), th)])) for th in np.linspace(-np.pi, np.pi, 8,
                                                                                                 endpoint=False)]
    return np.mean(vals, axis=0)


def test_car_value_rises_toward_goal_and_is_low_at_obstacles(car, car_build):
    b = car_build
    st = b.stats
    assert st["model"] == "dubins3d" and st["n_starts"] == 48
    assert st["n_goal"] + st["n_failed"] + st["n_missed"] + st["n_collision"] + st["n_trap"] == 48
    pts = _grid(car)
    out = car.classify(pts)
    v = _car_values(b, pts)
    free = (out == 0) & b.problem.start_feasible(np.column_stack([pts, np.zeros(len(pts))]))
    gd = _geodesic(b.problem, pts)
    near, mid, far = free & (gd < 3), free & (gd >= 3) & (gd < 6), free & (gd >= 6) & np.isfinite(gd)
    print("near/mid/far", v[near].mean(), v[mid].mean(), v[far].mean())
    assert v[near].mean() > v[mid].mean() > v[far].mean()
    inside = np.zeros(len(pts), dtype=bool)
    for box in car.obstacles:
        inside |= box.distance(pts) < car.collision_margin
    print("inside/free", v[inside].mean(), v[free].mean())
    assert v[inside].mean() < 0.0 < v[free].mean()
    # the terminal head: inside every collision zone (obstacle + margin) V_oc is the collision reward
    np.testing.assert_array_equal(v[inside], car.collision_reward)
    check = st["acceptance"]
    assert check["obstacle_contrast_min"] >= 0.5 and len(check["obstacles"]) == len(car.obstacles)
    for row in check["obstacles"]:
        assert row["v_center"] == row["v_margin_max"] == car.collision_reward


def _geodesic(spec, pts):
    field = GeodesicField(spec)
    return np.array([field.dist[field.cell(p)] for p in pts])


def test_quad_value_goal_above_trap(quad, quad_build):
    b = quad_build
    assert b.stats["model"] == "planar_quad6d"

    def v_at(x: float, z: float) -> float:
        return float(b.value.of_states(np.array([x, 0.0, z, 0.0, 0.0, 0.0])))

    gx, gz = quad.goal.center
    tx, tz = quad.trap.center
    near_goal = np.mean([v_at(gx - 1.3, gz), v_at(gx, gz - 1.3), v_at(gx - 1.0, gz - 1.0)])
    at_trap = np.mean([v_at(tx, tz), v_at(tx - 0.3, tz + 0.2), v_at(tx + 0.3, tz + 0.2)])
    print("goal/trap", near_goal, at_trap)
    assert near_goal > at_trap + 300.0
    assert v_at(gx, gz) > v_at(*quad.start.center)


def test_discounted_values_and_cut():
    np.testing.assert_allclose(discounted_values(np.array([0.0, 0.0, 1000.0]), 0.9), [810.0, 900.0, 1000.0])


def test_label_cuts_at_first_terminal(car):
    path = np.array([[-4.0, -4.0], [0.0, 0.0], [3.5, 3.5]])  # passes through the obstacle at (0, 0)
    assert label_trajectory(car, path) == ("collision", 1, -400.0)
    assert label_trajectory(car, np.array([[-4.0, -4.0], [-3.9, -4.0]]))[0] == "missed"
    # knots on both sides of the obstacle at (0, 0): only the sub-steps see the crossing
    assert label_trajectory(car, np.array([[-1.0, 0.0], [1.0, 0.0]]), 1)[0] == "missed"
    assert label_trajectory(car, np.array([[-1.0, 0.0], [1.0, 0.0], [1.2, 0.0]]), 4)[:2] == ("collision", 1)


def test_quad_value_is_clipped_beyond_its_support_and_exact_in_terminal_regions(quad, quad_build):
    from pgbaselines.baselines.oc.fit import ValueFunction

    vf = quad_build.value
    lo, hi = vf.support
    assert np.isinf(lo[0]) and np.isinf(lo[2])  # positions are not clipped
    ds = quad_build.dataset
    fitted = ~np.isin(ds.labels[ds.traj], ["terminal", "failed"])  # crash_weight 0: crash rollouts are outside
    assert hi[3] == ds.states[fitted][:, 3].max() and lo[5] == ds.states[fitted][:, 5].min()
    x0 = np.array([1.2, 0.0, 2.0, 0.0, 0.0, 0.0])
    fast = np.repeat(x0[None], 3, axis=0)
    fast[:, 3] = [hi[3], hi[3] + 5.0, hi[3] + 50.0]  # v_z at the support's edge and beyond
    from pgbaselines.baselines.oc.acceptance import doom_head_off

    with doom_head_off(vf):  # the regressor alone: clipped beyond the support
        v = vf.of_states(fast)
    assert v[1] == v[0] and v[2] == v[0]
    # climbing at 50 m/s past the support's edge the crash is certain: the doom head's value there
    doomed, v_doom = vf.doom.crash_value(quad, {n: fast[:, i] for i, n in enumerate(vf.state_names)}, oc_state=True)
    assert not doomed[0] and doomed[2]
    v = vf.of_states(fast)
    assert v[2] == v_doom[2] < quad.collision_reward * vf.doom.gamma_step ** 10
    # the terminal head: inside the pillar's collision zone and the trap, r(x) exactly
    cx, cz = quad.obstacles[3].center
    assert vf.of_states(np.array([cx, 0.0, cz, 0.0, 0.0, 0.0])) == quad.collision_reward
    assert vf.of_states(np.array([*quad.trap.center[:1], 0.0, quad.trap.center[1], 0.0, 0.0, 0.0])) == quad.trap_reward
    # observations go through the same clip and head; the state dict keeps both
    obs = np.zeros((2, quad.observation_size))
    obs[:, :6] = fast[1:]
    np.testing.assert_allclose(vf(obs), v[1:])
    again = ValueFunction.from_state_dict(vf.state_dict())
    assert again.terminal_head
    with pytest.raises(ValueError, match="attach"):
        again(obs)
    again.attach_task(quad)
    np.testing.assert_allclose(again(obs), v[1:], rtol=1e-6)
    check = quad_build.stats["acceptance"]
    assert check["beyond_support_rise"] == 0.0 and 0.0 <= check["coverage_share"] <= 1.0
    assert check["coverage_states"] > 0


def test_quad_dataset_has_wide_starts_up_to_the_physical_ranges(quad):
    from pgbaselines.baselines.oc.dataset import sample_starts
    from pgbaselines.baselines.oc.pipeline import problem_and_key, value_config

    cfg = value_config({"n_starts": 400, "terminal_samples": 0, "wide_share": 1.0})
    _, spec, _ = problem_and_key(quad, cfg)
    # √(a_up · h) with a_up = 2 · 11 / 1.25 − 9.81, h = 10 m; √(2 α ψ_max), α = 0.3 · 6 / 0.125, ψ_max = 1.4
    v_max, w_max = (7.79 * 10.0) ** 0.5, (2.0 * 14.4 * 1.4) ** 0.5
    assert spec.start_bounds[1] == pytest.approx((-v_max, v_max))
    assert spec.start_bounds[5] == pytest.approx((-w_max, w_max))
    assert spec.state_bounds[1] == (-2.0, 2.0)  # the MPC's own envelope is unchanged
    starts, _, _ = sample_starts(quad, spec, cfg.dataset)
    assert np.abs(starts[:, 1]).max() > 2.0 * 2 and np.abs(starts[:, 1]).max() <= v_max
    assert np.abs(starts[:, 4]).max() > 1.0 and np.abs(starts[:, 4]).max() <= 1.4
    rest_cfg = value_config({"n_starts": 400, "terminal_samples": 0, "wide_share": 0.0})
    near, _, _ = sample_starts(quad, spec, rest_cfg.dataset)
    assert np.abs(near[:, 1]).max() <= 0.5


def test_a_fast_start_widens_the_state_bounds_of_its_solve(quad):
    from pgbaselines.baselines.oc.pipeline import problem_and_key, value_config
    from pgbaselines.baselines.oc.solve import OCSolver

    _, spec, _ = problem_and_key(quad, value_config({"horizon": 5}))
    solver = OCSolver(spec)
    rest = np.array([1.2, 0.0, 2.0, 0.0, 0.0, 0.0])
    lo, hi = solver.variable_bounds(rest)
    np.testing.assert_array_equal(lo, solver._lbx)
    np.testing.assert_array_equal(hi, solver._ubx)
    fast = np.array([1.2, 5.0, 2.0, -3.0, 0.0, 0.0])
    lo, hi = solver.variable_bounds(fast)
    n = spec.model.n_states
    np.testing.assert_array_equal(hi[1 : 5 * n : n], 5.0)  # v_x ≤ 5 at every knot
    np.testing.assert_array_equal(lo[3 : 5 * n : n], -3.0)  # v_z ≥ −3 at every knot
    np.testing.assert_array_equal(hi[3 : 5 * n : n], 2.0)


def test_the_doom_head_never_fires_on_goal_reaching_paths(quad, car, quad_build, car_build):
    """At most 1 % of the states of the dataset's goal-reaching MPC paths are certified doomed,
    and the acceptance figures on doomed and crash states are stored with the entry."""
    for task, b in ((quad, quad_build), (car, car_build)):
        ds, vf = b.dataset, b.value
        goal = ds.labels[ds.traj] == "goal"
        assert goal.sum() > 50
        states = ds.states[goal]
        doomed, _ = vf.doom.check(task, {n: states[:, i] for i, n in enumerate(vf.state_names)}, oc_state=True)
        assert doomed.mean() <= 0.01
        check = b.stats["acceptance"]
        assert {"doom_gap", "crash_error_ratio", "return_rank_corr", "speed_gap", "advisory"} <= set(check)
        assert b.stats["doom_head"] is True
