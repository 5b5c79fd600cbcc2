"""Ray casting (envs/geometry.py) against hand-computed values and an independent reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pgbaselines.envs.geometry import (
    RayCaster,
    ray_box_distances,
    ray_directions,
    ray_map_distances,
)
from pgbaselines.envs.task_spec import Box

UNIT = Box((0.0, 0.0), (0.5, 0.5))
MAP = ((-5.0, 5.0), (-5.0, 5.0))


def _segment_reference(origin: np.ndarray, angle: float, boxes: tuple[Box, ...], bounds, max_range: float) -> float:
    """Nearest hit by intersecting the ray with every edge segment, one at a time (plain Python)."""
    ox, oy = origin
    dx, dy = math.cos(angle), math.sin(angle)
    best = max_range
    for b in boxes:
        if b.contains(origin):
            return 0.0
        (x0, y0), (x1, y1) = b.lower, b.upper
        for t_num, d, other_o, other_d, lo, hi in (
            (x0 - ox, dx, oy, dy, y0, y1), (x1 - ox, dx, oy, dy, y0, y1),
            (y0 - oy, dy, ox, dx, x0, x1), (y1 - oy, dy, ox, dx, x0, x1),
        ):  # fmt: skip
            if d != 0.0:
                t = t_num / d
                if t >= 0.0 and lo <= other_o + t * other_d <= hi:
                    best = min(best, t)
    (xl, xh), (yl, yh) = bounds
    for t in ((xh - ox) / dx if dx > 0 else (xl - ox) / dx if dx < 0 else math.inf,
              (yh - oy) / dy if dy > 0 else (yl - oy) / dy if dy < 0 else math.inf):
        best = min(best, t)
    return best


def test_hand_computed_box_and_wall_hits() -> None:
    origins = np.array([[-3.0, 0.0]])
    angles = np.array([[0.0, math.pi / 2, math.pi, math.pi / 4]])
    dirs = ray_directions(angles)
    boxes = ray_box_distances(origins, dirs, (UNIT,), 100.0)
    walls = ray_map_distances(origins, dirs, MAP, 100.0)
    assert boxes[0, 0] == pytest.approx(2.5)  # straight at the face x = −0.5 (sin 0 = 0 exactly)
    assert boxes[0, 1:].tolist() == [100.0, 100.0, 100.0]  # misses: range
    assert walls[0].tolist() == pytest.approx([8.0, 5.0, 2.0, 5.0 * math.sqrt(2.0)])


def test_inside_box_and_outside_map_read_zero_and_range_clips() -> None:
    dirs = ray_directions(np.array([[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]))
    origins = np.array([[0.1, -0.2], [6.0, 0.0]])
    assert ray_box_distances(origins[:1], dirs[:1], (UNIT,), 5.0).tolist() == [[0.0, 0.0, 0.0]]
    assert ray_map_distances(origins[1:], dirs[1:], MAP, 5.0).tolist() == [[0.0, 0.0, 0.0]]
    caster = RayCaster((UNIT,), MAP, 1.0)
    assert caster.cast(np.array([[-4.0, 0.0]]), np.array([[0.0, math.pi]])).tolist() == [[1.0, 1.0]]


def test_ray_touching_a_corner_and_box_behind_the_ray() -> None:
    caster = RayCaster((UNIT,), MAP, 10.0)
    # diagonal ray through the corner (−0.5, −0.5) from (−1.5, −1.5): distance √2
    d = caster.cast(np.array([[-1.5, -1.5], [2.0, 0.0]]), np.array([[math.pi / 4], [0.0]]))
    assert d[0, 0] == pytest.approx(math.sqrt(2.0))
    assert d[1, 0] == pytest.approx(3.0)  # box behind, wall ahead at x = 5


def test_matches_segment_reference_on_random_batches() -> None:
    rng = np.random.default_rng(7)
    boxes = tuple(Box(tuple(rng.uniform(-4, 4, 2)), tuple(rng.uniform(0.1, 1.0, 2))) for _ in range(5))
    caster = RayCaster(boxes, MAP, 6.0)
    origins = rng.uniform(-5, 5, (40, 2))
    angles = rng.uniform(-math.pi, math.pi, (40, 8))
    angles[:5] = np.arange(8) * math.pi / 4  # axis-aligned rays: exact zeros in the direction
    got = caster.cast(origins, angles)
    assert got.shape == (40, 8)
    for n in range(40):
        for r in range(8):
            want = _segment_reference(origins[n], angles[n, r], boxes, MAP, 6.0)
            assert got[n, r] == pytest.approx(want, abs=1e-9), (n, r)


def test_vectorised_collides_equals_the_per_box_formulas() -> None:
    """TaskSpec.collides evaluates all boxes at once; it must equal Box.distance / Box.inflated
    applied box by box, including points exactly on every collision boundary."""
    from pgbaselines.envs import task_spec_of

    for env_id in ("pgbaselines/CarNav-v1", "pgbaselines/QuadTrap-v1"):
        spec = task_spec_of(env_id)
        m = spec.collision_margin
        pts = [np.random.default_rng(1).uniform(-6, 11, (20000, 2))]
        for box in spec.obstacles:
            for grow in (m - 1e-9, m, m + 1e-9):
                h = np.asarray(box.half_extents) + grow
                pts.append(np.asarray(box.center) + h * np.array([[1, 0], [0, 1], [-1, 0], [0, -1], [1, 1]]))
        p = np.concatenate(pts)
        (x_lo, x_hi), (y_lo, y_hi) = spec.map_bounds
        want = (p[:, 0] < x_lo + m) | (p[:, 0] > x_hi - m) | (p[:, 1] < y_lo + m) | (p[:, 1] > y_hi - m)
        for box in spec.obstacles:
            want |= box.distance(p) < m if spec.collision_shape == "round" else box.inflated(m).contains(p)
        assert np.array_equal(spec.collides(p), want), env_id
