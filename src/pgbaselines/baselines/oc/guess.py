"""Cold-start initial guesses for the NLP: a geodesic path to the goal, or a model rollout.

IPOPT converges to a local optimum near its initial guess; with obstacles the homotopy class
(which side of each obstacle) is decided by the guess. A straight rollout from x_0 runs through
walls and obstacles and leaves IPOPT many random starts unconverged. The ``"path"`` guess
follows the shortest 8-connected grid path around the keep-out regions (Dijkstra from the goal,
computed once per solver), resampled at the cruise speed, with headings/velocities from finite
differences; the dynamics then only need refining.
"""

from __future__ import annotations

import dataclasses
import heapq
import math

import numpy as np

from pgbaselines.baselines.oc.problem import ProblemSpec

_STEPS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


class GeodesicField:
    """Geodesic distance [m] to the terminal set on a grid over the map, around the keep-out
    superellipses (cells whose centre violates a constraint are blocked)."""

    def __init__(self, spec: ProblemSpec, resolution: float = 0.1) -> None:
        assert spec.position_bounds is not None
        (x_lo, x_hi), (y_lo, y_hi) = spec.position_bounds
        self.res = resolution
        self.origin = np.array([x_lo, y_lo])
        nx = max(2, math.ceil((x_hi - x_lo) / resolution) + 1)
        ny = max(2, math.ceil((y_hi - y_lo) / resolution) + 1)
        xs = x_lo + resolution * np.arange(nx)
        ys = y_lo + resolution * np.arange(ny)
        self.centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (nx, ny, 2)
        free = np.ones((nx, ny), dtype=bool)
        for ob in spec.obstacles:
            free &= ~ob.contains(self.centres)
        self.free = free
        goal = np.asarray(spec.goal_center)
        radius = spec.goal_radius if spec.goal_radius is not None else resolution
        targets = free & (np.linalg.norm(self.centres - goal, axis=-1) <= max(radius, resolution))
        self.dist = _dijkstra(free, targets, resolution)

    def cell(self, p: np.ndarray) -> tuple[int, int]:
        i, j = np.round((np.asarray(p) - self.origin) / self.res).astype(int)
        i = int(np.clip(i, 0, self.free.shape[0] - 1))
        j = int(np.clip(j, 0, self.free.shape[1] - 1))
        if not np.isfinite(self.dist[i, j]):  # start next to a blocked cell: nearest reachable one
            reach = np.argwhere(np.isfinite(self.dist))
            if reach.size == 0:
                return i, j
            k = int(np.argmin(np.sum((reach - [i, j]) ** 2, axis=1)))
            i, j = (int(v) for v in reach[k])
        return i, j

    def path(self, p0: np.ndarray) -> np.ndarray:
        """Positions (K, 2) from p0 down the distance field to the terminal set."""
        i, j = self.cell(p0)
        pts = [np.asarray(p0, dtype=float)]
        nx, ny = self.free.shape
        for _ in range(nx * ny):
            if not np.isfinite(self.dist[i, j]) or self.dist[i, j] <= 0.0:
                break
            best, nxt = self.dist[i, j], None
            for di, dj in _STEPS:
                a, b = i + di, j + dj
                if 0 <= a < nx and 0 <= b < ny and self.dist[a, b] < best:
                    best, nxt = self.dist[a, b], (a, b)
            if nxt is None:
                break
            i, j = nxt
            pts.append(self.centres[i, j])
        return np.stack(pts)


def _dijkstra(free: np.ndarray, targets: np.ndarray, res: float) -> np.ndarray:
    dist = np.full(free.shape, np.inf)
    heap: list[tuple[float, int, int]] = []
    for i, j in np.argwhere(targets):
        dist[i, j] = 0.0
        heap.append((0.0, int(i), int(j)))
    heapq.heapify(heap)
    nx, ny = free.shape
    costs = [res * math.hypot(di, dj) for di, dj in _STEPS]
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for (di, dj), c in zip(_STEPS, costs, strict=True):
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and free[a, b] and d + c < dist[a, b]:
                dist[a, b] = d + c
                heapq.heappush(heap, (d + c, a, b))
    return dist


def _resample(path: np.ndarray, ds: float, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.minimum(ds * np.arange(n), s[-1])
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], axis=-1)


def _turn_rate_limit(spec: ProblemSpec) -> float:
    """Largest turn rate [rad/s] of the model: its ω control or ω state bound (a curvature model:
    κ_max · v_max), else 2 rad/s."""
    model = spec.model
    if "kappa" in model.control_names and "v" in model.control_names and spec.control_bounds is not None:
        k_lo, k_hi = spec.control_bounds[model.control_names.index("kappa")]
        v_lo, v_hi = spec.control_bounds[model.control_names.index("v")]
        return float(min(-k_lo, k_hi) * max(abs(v_lo), abs(v_hi)))
    if "omega" in model.control_names and spec.control_bounds is not None:
        lo, hi = spec.control_bounds[model.control_names.index("omega")]
        return float(min(-lo, hi))
    if "omega" in model.state_names and spec.state_bounds is not None:
        lo, hi = spec.state_bounds[model.state_names.index("omega")]
        if np.isfinite(lo) and np.isfinite(hi):
            return float(min(-lo, hi))
    return 2.0


def _pursuit(path: np.ndarray, th0: float, ds: float, H: int, dth_max: float, flip: bool = False) -> np.ndarray:
    """Positions p_0..p_H of a unicycle (step ds [m], turn ≤ dth_max [rad] per step) that chases
    a look-ahead point 3 steps down the path (pure pursuit), then circles the path's end.
    ``flip``: make the first turn the long way round (the other side of a nearby obstacle)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s_path = np.concatenate([[0.0], np.cumsum(seg)])
    p, th = np.asarray(path[0], dtype=float), th0
    out = [p.copy()]
    for _ in range(H):
        k = int(np.argmin(np.linalg.norm(path - p, axis=1)))
        target_s = min(s_path[k] + 3.0 * ds, s_path[-1])
        tgt = np.array([np.interp(target_s, s_path, path[:, 0]), np.interp(target_s, s_path, path[:, 1])])
        d = tgt - p
        if np.hypot(*d) > 1e-9:
            err = math.remainder(math.atan2(d[1], d[0]) - th, 2 * math.pi)
            if flip and abs(err) > dth_max:
                err -= math.copysign(2 * math.pi, err)
            else:
                flip = False
            th += float(np.clip(err, -dth_max, dth_max))
        p = p + ds * np.array([math.cos(th), math.sin(th)])
        out.append(p.copy())
    return np.stack(out)


def path_guess(
    spec: ProblemSpec, field: GeodesicField, x0: np.ndarray, flip: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """States x_1..x_H (H, n) and controls (H, m) along the geodesic path from x0."""
    model, H, dt = spec.model, spec.horizon, spec.dt
    ix, iy = spec.position_in_state
    names = model.state_names
    path = field.path(x0[[ix, iy]])
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) if len(path) > 1 else 0.0
    params = dict(model.params)
    if "v" in params:  # constant-speed model: the path is travelled at its speed
        ds = params["v"] * dt
    else:  # arrive after ≈ 70 % of the horizon, between 0.3 and 2 m/s
        ds = float(np.clip(length / (0.7 * H), 0.3 * dt, 2.0 * dt))
    if "theta" in names:  # heading-limited unicycle pursuing the path: respects x0's heading
        P = _pursuit(path, float(x0[names.index("theta")]), ds, H, _turn_rate_limit(spec) * dt, flip)
    else:
        P = _resample(path, ds, H + 1)  # positions p_0..p_H
    dP = np.diff(P, axis=0) / dt  # [m/s]
    speed = np.linalg.norm(dP, axis=1)
    X = np.repeat(np.asarray(x0, dtype=float)[None], H + 1, axis=0)
    X[:, ix], X[:, iy] = P[:, 0], P[:, 1]
    if "theta" in names:  # heading along the path, continuous from x0's heading
        raw = np.arctan2(dP[:, 1], dP[:, 0])
        raw = np.where(speed > 1e-6, raw, np.nan)
        th = [float(x0[names.index("theta")])]
        for a in raw:
            a = th[-1] if np.isnan(a) else a
            th.append(th[-1] + math.remainder(a - th[-1], 2 * math.pi))
        X[:, names.index("theta")] = th
    for axis, i in enumerate((ix, iy)):  # the velocity of each position axis: v_x, v_y or v_z
        comp = f"v_{names[i]}"
        if comp in names:
            X[1:, names.index(comp)] = dP[:, axis]
    if "v" in names:
        X[1:, names.index("v")] = speed
    U = np.broadcast_to(model.nominal(), (H, model.n_controls)).copy()
    if "theta" in names:
        rate = np.diff(X[:, names.index("theta")]) / dt
        if "omega" in model.control_names:
            U[:, model.control_names.index("omega")] = rate
        if "omega" in names:
            X[1:, names.index("omega")] = rate
    if "v" in model.control_names:
        U[:, model.control_names.index("v")] = speed
        if "kappa" in model.control_names and "theta" in names:  # curvature = turn rate / speed
            rate = np.diff(X[:, names.index("theta")]) / dt
            U[:, model.control_names.index("kappa")] = np.where(speed > 1e-6, rate / np.maximum(speed, 1e-6), 0.0)
    return X[1:], U


def reverse_guess(spec: ProblemSpec, field: GeodesicField, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Back up straight at the lowest speed for a quarter of the horizon, then follow the
    geodesic path from there (a car facing a wall it cannot turn away from). None for models
    without a reversing speed control."""
    model = spec.model
    if "v" not in model.control_names or "theta" not in model.state_names or spec.control_bounds is None:
        return None
    v_lo = spec.control_bounds[model.control_names.index("v")][0]
    if not v_lo < 0.0:
        return None
    k = max(1, spec.horizon // 4)
    names = model.state_names
    ix, iy, it = spec.position_in_state[0], spec.position_in_state[1], names.index("theta")
    back = np.repeat(np.asarray(x0, dtype=float)[None], k, axis=0)
    steps = np.arange(1, k + 1) * (0.5 * v_lo * spec.dt)  # [m] at half the reverse speed
    back[:, ix] += steps * math.cos(float(x0[it]))
    back[:, iy] += steps * math.sin(float(x0[it]))
    rest_x, rest_u = path_guess(dataclasses.replace(spec, horizon=spec.horizon - k), field, back[-1])
    u_back = np.broadcast_to(model.nominal(), (k, model.n_controls)).copy()
    u_back[:, model.control_names.index("v")] = 0.5 * v_lo
    return np.vstack([back, rest_x]), np.vstack([u_back, rest_u])


def rollout_guess(spec: ProblemSpec, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States x_1..x_H and controls under the model's nominal control (zero turn, hover)."""
    U = np.broadcast_to(spec.model.nominal(), (spec.horizon, spec.model.n_controls)).copy()
    X = spec.model.simulate(x0, U, spec.dt, spec.integrator)[1:]
    return X, U
