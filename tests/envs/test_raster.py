"""The one quick-look raster (envs/raster.py) behind every env's render()."""

from __future__ import annotations

import numpy as np
import pytest

from pgbaselines.envs import ENV_IDS, make_env, task_spec_of
from pgbaselines.envs.raster import OBSTACLE, RAY, REGION_COLORS, ROBOT, Raster


def _has(img: np.ndarray, color: tuple[int, int, int]) -> bool:
    return bool(np.all(img == np.array(color, dtype=np.uint8), axis=-1).any())


def test_background_is_the_task_spec_and_paint_draws_polylines() -> None:
    spec = task_spec_of("pgbaselines/CarNav-v1")
    assert spec is not None
    raster = Raster(spec.map_bounds, px_per_m=10.0)
    img = raster.background(spec)
    assert img.shape == (100, 100, 3) and img.dtype == np.uint8
    # pixel (row, col) ↔ centre (x_lo + (col + ½)/ppm, y_hi − (row + ½)/ppm)
    assert tuple(raster.grid[0, 0]) == (-4.95, 4.95)
    assert np.array_equal(img[50, 50], OBSTACLE)  # the box at the origin
    assert np.array_equal(img[0, 0], REGION_COLORS[2])  # the wall band is collision zone
    assert np.array_equal(img[15, 85], REGION_COLORS[1])  # the goal disc at (3.5, 3.5)
    raster.paint(img, RAY, polyline=np.array([[-4.0, -4.0], [-2.0, -4.0], [9.0, -4.0]]))  # leaves the map
    row = np.all(img[90] == np.array(RAY, dtype=np.uint8), axis=-1)
    assert row[10:100].all() and not row[:10].any()  # solid from x = −4 m, cut at the image edge


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_every_env_renders_the_same_picture_kinds(env_id: str) -> None:
    env = make_env(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    spec = env.unwrapped.task_spec
    (x_lo, x_hi), (y_lo, y_hi) = spec.map_bounds
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[0] / img.shape[1] == (y_hi - y_lo) / (x_hi - x_lo)
    assert _has(img, RAY) and _has(img, ROBOT) and _has(img, OBSTACLE) and _has(img, tuple(REGION_COLORS[1]))
