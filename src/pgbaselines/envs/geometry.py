"""Exact, vectorised ray casting against axis-aligned rectangles and the map's walls.

Both environments sense with 8 rays from the robot's centre: a lidar on the car, a laser
rangefinder on the quadrotor. A ray hits an obstacle where it first enters the closed rectangle
(slab method) and hits the map where it leaves the map rectangle. Everything is plain numpy on
whole batches — ``N`` origins × ``R`` rays × ``K`` boxes — with no Python loop over robots,
so that a batch of 64 robots costs a few dozen numpy calls per step.

Conventions: positions are 2D in the plane of motion [m]; ray directions are unit vectors, so
the ray parameter ``t`` is a distance [m]; every distance is clipped to ``max_range`` [m]. A ray
whose origin lies inside (or on) an obstacle or outside the map reads 0.

Exactness: the slab method is exact in floating point except for one measure-zero case. A
direction component that is exactly zero (e.g. ``sin(0)``) is replaced by ±1e-300 so that
``0 · ∞`` never produces NaN; the slab test then stays exact, except that a ray running exactly
along a box's edge line (origin coordinate equal to the edge coordinate, direction parallel to it)
counts as touching the box on one side of the edge and missing on the other.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class BoxLike(Protocol):
    """An axis-aligned rectangle as the ray caster reads it (``task_spec.Box`` is one). A protocol,
    so that this module imports nothing of the suite and ``task_spec`` can build on it."""

    @property
    def center(self) -> tuple[float, float]: ...  # [m]

    @property
    def half_extents(self) -> tuple[float, float]: ...  # [m]


# Replacement of an exactly-zero direction component: 1/1e-300 = 1e300 is finite, so the slab
# products stay finite (no 0·inf = NaN) and far beyond any map size.
_TINY = 1e-300


@functools.cache
def fan_offsets(n_rays: int) -> np.ndarray:
    """Angles [rad] (n_rays,) of a fan of ``n_rays`` evenly spaced rays relative to the heading the
    fan turns with: ray k at 2πk / n_rays, ray 0 straight ahead (read-only, built once per size).

    The one definition of the fan: ``TaskSpec.ray_angles`` adds it to the heading and
    ``RayCaster.cast_fan`` rotates its cosines and sines."""
    offsets = 2.0 * np.pi * np.arange(n_rays) / n_rays
    offsets.flags.writeable = False
    return offsets


def fan_angles(heading: np.ndarray, sign: float, n_rays: int) -> np.ndarray:
    """World angles [rad] (..., n_rays) of the fan at headings (...) [rad]: ``sign · heading +
    fan_offsets(n_rays)`` (``sign`` −1 for a fan that turns against the heading angle)."""
    return sign * np.asarray(heading, dtype=np.float64)[..., None] + fan_offsets(n_rays)


def ray_directions(angles: np.ndarray) -> np.ndarray:
    """Unit vectors (..., 2) of the given ray angles [rad] (from the first axis towards the second)."""
    a = np.asarray(angles, dtype=np.float64)
    return np.stack((np.cos(a), np.sin(a)), axis=-1)


def _safe_inverse(d: np.ndarray) -> np.ndarray:
    """1/d with exact zeros replaced by ±_TINY first (see the module docstring)."""
    if not d.all():
        d = np.where(d == 0.0, np.copysign(_TINY, d), d)
    return 1.0 / d


def boxes_to_arrays(boxes: Sequence[BoxLike]) -> tuple[np.ndarray, np.ndarray]:
    """Centres (K, 2) and half extents (K, 2) [m] of a tuple of boxes."""
    if not boxes:
        return np.zeros((0, 2)), np.zeros((0, 2))
    centers = np.array([b.center for b in boxes], dtype=np.float64)
    halves = np.array([b.half_extents for b in boxes], dtype=np.float64)
    return centers, halves


# The internal functions use an "axis-first" layout so that numpy broadcasts over outer
# dimensions and runs long contiguous inner loops: origins (2, N), inverse directions and their
# absolute values (2, R, N), box centres and half extents (2, K, 1), rather than (N, R, K, 2)
# with reductions over short trailing axes.


def _box_hits(origins: np.ndarray, inv: np.ndarray, abs_inv: np.ndarray, centers: np.ndarray,
              halves: np.ndarray) -> np.ndarray:
    """Distance (R, N) to the nearest box along each ray, +inf where no box is hit.

    Slab method written around the box centre: along axis j the ray is inside the slab for
    ``t ∈ (c_j − o_j)/d_j ∓ h_j/|d_j|``; it hits the closed box where the intervals of both axes
    overlap at some ``t ≥ 0``; the distance is the entry time, clipped at 0 for inside origins.
    """
    if centers.shape[1] == 0:
        return np.full(inv.shape[1:], np.inf)
    rel = (centers - origins[:, None, :])[:, None]  # (2, 1, K, N) [m] box centre minus origin
    mid = rel * inv[:, :, None, :]  # (2, R, K, N) ray time of crossing the box's centre line
    half = halves[:, None] * abs_inv[:, :, None, :]  # half the time spent inside each slab
    near = mid - half
    far = np.add(mid, half, out=mid)
    t_hit = np.maximum(near[0], near[1])  # (R, K, N) entry into the box
    np.maximum(t_hit, 0.0, out=t_hit)  # origins inside a box read 0
    t_exit = np.minimum(far[0], far[1], out=near[0])
    np.copyto(t_hit, np.inf, where=t_exit < t_hit)  # the slabs do not overlap ahead: a miss
    return t_hit.min(axis=1)


def _map_exits(origins: np.ndarray, inv: np.ndarray, abs_inv: np.ndarray, center: np.ndarray,
               half: np.ndarray) -> np.ndarray:
    """Distance (R, N) at which each ray leaves the map rectangle (centre and half extents
    (2, 1) [m]); 0 for origins outside it."""
    rel = center - origins  # (2, N)
    far = rel[:, None, :] * inv + half[:, None] * abs_inv  # (2, R, N) exit time per axis
    t_exit = np.minimum(far[0], far[1])  # (R, N)
    outside = np.abs(rel) > half  # (2, N) the origin is beyond a wall on that axis
    np.copyto(t_exit, 0.0, where=outside[0] | outside[1])
    return t_exit


def _axis_first(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    o = np.ascontiguousarray(np.asarray(origins, dtype=np.float64).T)  # (2, N)
    d = np.ascontiguousarray(np.moveaxis(np.asarray(directions, dtype=np.float64), -1, 0).swapaxes(1, 2))
    return o, d  # d: (2, R, N)


def ray_box_distances(
    origins: np.ndarray, directions: np.ndarray, boxes: Sequence[BoxLike], max_range: float
) -> np.ndarray:
    """Distance [m] (N, R) from each origin (N, 2) along each unit direction (N, R, 2) to the
    nearest of ``boxes``, clipped to ``max_range``; 0 when the origin is inside a box."""
    centers, halves = boxes_to_arrays(boxes)
    o, d = _axis_first(origins, directions)
    inv = _safe_inverse(d)
    dist = _box_hits(o, inv, np.abs(inv), centers.T[:, :, None], halves.T[:, :, None])
    return np.minimum(dist, max_range).T


def ray_map_distances(
    origins: np.ndarray,
    directions: np.ndarray,
    map_bounds: tuple[tuple[float, float], tuple[float, float]],
    max_range: float,
) -> np.ndarray:
    """Distance [m] (N, R) from each origin (N, 2) inside the map to the map's wall along each unit
    direction (N, R, 2), clipped to ``max_range``; 0 for origins outside the map."""
    o, d = _axis_first(origins, directions)
    inv = _safe_inverse(d)
    b = np.asarray(map_bounds, dtype=np.float64)
    exits = _map_exits(o, inv, np.abs(inv), 0.5 * (b[:, :1] + b[:, 1:]), 0.5 * (b[:, 1:] - b[:, :1]))
    return np.minimum(exits, max_range).T


@functools.cache
def _fan(n_rays: int) -> tuple[np.ndarray, np.ndarray]:
    """Cosines and sines (R, 1) of ``fan_offsets(n_rays)``, computed once per fan size."""
    offsets = fan_offsets(n_rays)
    return np.cos(offsets)[:, None], np.sin(offsets)[:, None]


@dataclass(frozen=True)
class RayCaster:
    """Rangefinder against fixed boxes and map walls, with the box arrays built once.

    ``cast(origins, angles)``: readings [m] (N, R) of rays from origins (N, 2) at world angles
    (N, R) [rad] — the distance to the first obstacle surface or wall, clipped to ``max_range``.
    ``cast_axis_first(origins, cos, sin)`` is the fast path used by the envs: origins (2, N),
    direction components (R, N) each, result (R, N).
    """

    boxes: tuple[BoxLike, ...]
    map_bounds: tuple[tuple[float, float], tuple[float, float]]
    max_range: float  # [m]
    _centers: np.ndarray = field(init=False, repr=False, compare=False)
    _halves: np.ndarray = field(init=False, repr=False, compare=False)
    _map_center: np.ndarray = field(init=False, repr=False, compare=False)
    _map_half: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        centers, halves = boxes_to_arrays(self.boxes)
        b = np.asarray(self.map_bounds, dtype=np.float64)
        object.__setattr__(self, "_centers", np.ascontiguousarray(centers.T[:, :, None]))  # (2, K, 1)
        object.__setattr__(self, "_halves", np.ascontiguousarray(halves.T[:, :, None]))
        object.__setattr__(self, "_map_center", 0.5 * (b[:, :1] + b[:, 1:]))  # (2, 1)
        object.__setattr__(self, "_map_half", 0.5 * (b[:, 1:] - b[:, :1]))

    def cast_axis_first(self, origins: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
        inv = _safe_inverse(np.stack((cos, sin)))  # (2, R, N)
        abs_inv = np.abs(inv)
        dist = _box_hits(origins, inv, abs_inv, self._centers, self._halves)
        np.minimum(dist, _map_exits(origins, inv, abs_inv, self._map_center, self._map_half), out=dist)
        return np.minimum(dist, self.max_range, out=dist)

    def cast_fan(self, origins: np.ndarray, heading: np.ndarray, sign: float, n_rays: int) -> np.ndarray:
        """Readings (R, N) of ``n_rays`` rays at world angles ``fan_angles(heading, sign, n_rays)``
        from origins (2, N), headings (N,) [rad]. The directions come from rotating the fixed fan
        by the heading (two trig calls per robot instead of two per ray)."""
        ca, sa = _fan(n_rays)  # (R, 1) cos, sin of the fan offsets
        c, s = np.cos(heading), sign * np.sin(heading)  # (N,)
        d = np.empty((2, n_rays, heading.shape[0]))
        np.subtract(ca * c, sa * s, out=d[0])  # cos(a + b) = cos a cos b − sin a sin b
        np.add(ca * s, sa * c, out=d[1])  # sin(a + b) = sin a cos b + cos a sin b
        inv = _safe_inverse(d)
        abs_inv = np.abs(inv)
        dist = _box_hits(origins, inv, abs_inv, self._centers, self._halves)
        np.minimum(dist, _map_exits(origins, inv, abs_inv, self._map_center, self._map_half), out=dist)
        return np.minimum(dist, self.max_range, out=dist)

    def cast(self, origins: np.ndarray, angles: np.ndarray) -> np.ndarray:
        o = np.ascontiguousarray(np.asarray(origins, dtype=np.float64).T)
        a = np.ascontiguousarray(np.asarray(angles, dtype=np.float64).T)  # (R, N)
        return self.cast_axis_first(o, np.cos(a), np.sin(a)).T
