"""The fitted V_oc at small settings has the orderings of paper Fig. 4; dataset bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.baselines.oc.dataset import discounted_values, label_trajectory
from pgbaselines.baselines.oc.guess import GeodesicField
from pgbaselines.baselines.oc.pipeline import build

TINY = {"n_starts": 48, "terminal_samples": 800, "steps": 2500, "n_workers": 1, "progress": False,
        "acceptance_paths": 6}


@pytest.fixture(scope="module")
def car_build(car, tmp_path_factory):
    return build(car, {**TINY, "cache_dir": str(tmp_path_factory.mktemp("occ"))})


@pytest.fixture(scope="module")
def quad_build(quad, tmp_path_factory):
    return build(quad, {**TINY, "cache_dir": str(tmp_path_factory.mktemp("ocq"))})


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
    assert v[inside].mean() < 0.0 < v[free].mean()  # the −400 samples pull V_oc below "nothing happens"
    d_obst = np.min([box.distance(pts) for box in car.obstacles], axis=0)
    band = free & (d_obst < car.collision_margin + 0.3) & (gd > 2) & (gd < 7)
    clear = free & (d_obst > car.collision_margin + 1.0) & (gd > 2) & (gd < 7)
    print("band/clear", v[band].mean(), v[clear].mean())
    assert v[band].mean() < v[clear].mean()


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
