"""Quick-look top-down rasters of a task: what every env's ``render()`` returns in "rgb_array" mode.

A ``Raster`` is the pixel grid over a TaskSpec's map (pixel centres in [m], image rows going
downwards, ``px_per_m`` pixels per metre). ``background`` paints the RL info itself — each pixel
coloured by ``TaskSpec.classify`` of its centre (free white, goal green, collision zone pink, trap
orange), the obstacles grey — so the picture shows the geometry the reward uses. ``paint`` colours
the pixels under a mask or along a polyline; ``paint_rays`` draws the range readings.

Numpy only and cheap, for a viewer or a video; the documented figure is ``envs.maps``
(matplotlib, with legend and axes).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .task_spec import TaskSpec

Color = tuple[int, int, int]

# Region colours indexed by the TaskSpec.classify code: none (free), goal, collision, trap.
REGION_COLORS = np.array([[255, 255, 255], [120, 220, 120], [255, 205, 205], [255, 200, 90]], dtype=np.uint8)
OBSTACLE: Color = (90, 90, 90)
RAY: Color = (40, 90, 220)
ROBOT: Color = (220, 30, 30)


@dataclass(frozen=True)
class Raster:
    """The pixel grid of a map: ``xs`` (W,) and ``ys`` (H,) are the pixel centres [m]."""

    map_bounds: tuple[tuple[float, float], tuple[float, float]]  # [m] ((x_lo, x_hi), (y_lo, y_hi))
    px_per_m: float

    @cached_property
    def xs(self) -> np.ndarray:
        (x_lo, x_hi), _ = self.map_bounds
        return x_lo + (np.arange(int((x_hi - x_lo) * self.px_per_m)) + 0.5) / self.px_per_m

    @cached_property
    def ys(self) -> np.ndarray:
        _, (y_lo, y_hi) = self.map_bounds
        return y_hi - (np.arange(int((y_hi - y_lo) * self.px_per_m)) + 0.5) / self.px_per_m  # image rows go down

    @cached_property
    def grid(self) -> np.ndarray:
        """Pixel centres (H, W, 2) [m]."""
        return np.stack(np.meshgrid(self.xs, self.ys), axis=-1)

    def background(self, spec: TaskSpec) -> np.ndarray:
        """The task's regions and obstacles (H, W, 3) uint8."""
        img = REGION_COLORS[spec.classify(self.grid)]
        for box in spec.obstacles:
            img[box.contains(self.grid)] = OBSTACLE
        return img

    def paint(self, img: np.ndarray, color: Color, *, mask: np.ndarray | None = None,
              polyline: np.ndarray | None = None) -> None:
        """Colour the pixels where ``mask`` (H, W) is true and those the ``polyline`` (P, 2) [m]
        passes through (sampled every half pixel; points off the image are left out)."""
        if mask is not None:
            img[mask] = color
        if polyline is None or len(polyline) == 0:
            return
        pts = np.asarray(polyline, dtype=np.float64).reshape(-1, 2)
        pieces = [pts[:1]]
        for a, b in itertools.pairwise(pts):
            n = max(2, math.ceil(2.0 * math.dist(a, b) * self.px_per_m) + 1)  # ≤ half a pixel apart
            pieces.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
        pts = np.concatenate(pieces)
        (x_lo, _), (_, y_hi) = self.map_bounds
        cols = np.floor((pts[:, 0] - x_lo) * self.px_per_m).astype(int)
        rows = np.floor((y_hi - pts[:, 1]) * self.px_per_m).astype(int)
        ok = (cols >= 0) & (cols < img.shape[1]) & (rows >= 0) & (rows < img.shape[0])
        img[rows[ok], cols[ok]] = color

    def paint_rays(self, img: np.ndarray, origin: np.ndarray, angles: np.ndarray, distances: np.ndarray,
                   color: Color = RAY) -> None:
        """One segment per ray from ``origin`` (2,) [m] at world ``angles`` (R,) [rad] up to the
        measured ``distances`` (R,) [m]."""
        o = np.asarray(origin, dtype=np.float64)
        for a, d in zip(np.asarray(angles).tolist(), np.asarray(distances).tolist(), strict=True):
            self.paint(img, color, polyline=np.stack((o, o + d * np.array([math.cos(a), math.sin(a)]))))

    def rotated_box(self, center: np.ndarray, heading: float, half_length: float, half_width: float) -> np.ndarray:
        """Mask (H, W) of a rectangle [m] turned by ``heading`` [rad] (``half_length`` along it)."""
        rel = self.grid - np.asarray(center, dtype=np.float64)
        c, s = math.cos(heading), math.sin(heading)
        along, across = rel[..., 0] * c + rel[..., 1] * s, -rel[..., 0] * s + rel[..., 1] * c
        return (np.abs(along) <= half_length) & (np.abs(across) <= half_width)


def circle(center: np.ndarray, radius: float, n: int = 60) -> np.ndarray:
    """A closed polyline (n, 2) [m] around the circle of ``radius`` [m] at ``center``."""
    t = np.linspace(0.0, 2.0 * math.pi, n)
    return np.asarray(center, dtype=np.float64) + radius * np.stack((np.cos(t), np.sin(t)), axis=-1)
