"""The configuration space: the map's obstacles and those the sonar sees, a hard footprint and a soft clearance cost.

The map image marks obstacles dark (``MapGeoreference.obstacle_threshold``).
Obstacles met on the way live in an ``ObstacleLayer`` of their own (marks
that the sonar refreshes, clears and lets decay), so they never touch the
map. From both, an exact Euclidean distance transform (OpenCV) gives every
pixel's clearance ``d``, the distance of its centre to the nearest occupied
pixel; then, after Nav2's inflation layer:

- ``free``: ``d > inflation_m``, the hard part (the robot's footprint, half
  its diagonal, for the grid planner; footprint plus a margin for the
  paper's RRT, which has no soft cost).
- ``cost``: per metre travelled, ``1 + weight * exp(-scaling * (d - inflation_m - berth))``,
  capped at ``1 + weight`` and ``1`` beyond ``inflation_m + berth + reach``:
  a route prefers the middle of a wide way and still threads a gap just
  wider than the robot. ``berth`` grows with the pose's uncertainty
  (``set_berth``): a wider berth when the robot is less sure where it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from services.common.geomap import GeoMap


@dataclass(frozen=True)
class Clearance:
    """The soft clearance cost beyond the hard footprint (Nav2's inflation layer, in metres)."""

    weight: float = 1.0
    """Extra cost per metre at the footprint's edge: 1 doubles the price of a metre there."""
    scaling_per_m: float = 3.0
    """How fast the extra cost decays with clearance, 1/m (Nav2's cost_scaling_factor)."""
    reach_m: float = 1.5
    """Beyond footprint + berth + this, the extra cost is zero."""


NO_CLEARANCE = Clearance(weight=0.0)


@dataclass
class Grid:
    """A north-up grid in the ENU plane: ``shape`` (rows, cols), metres per pixel, the top-left corner."""

    shape: tuple[int, int]
    mpp: float
    corner_east: float
    corner_north: float

    def cell(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, col) of the pixel holding ENU (x, y), or None off the grid."""
        col = math.floor((x - self.corner_east) / self.mpp)
        row = math.floor((self.corner_north - y) / self.mpp)
        if 0 <= row < self.shape[0] and 0 <= col < self.shape[1]:
            return row, col
        return None

    def samples(
        self, a: tuple[float, float], b: tuple[float, float], spacing_m: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(rows, cols) of points ``spacing_m`` apart along a-b, ends included (possibly off the grid)."""
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        t = np.linspace(0.0, 1.0, max(1, math.ceil(length / spacing_m)) + 1)
        cols = np.floor((a[0] + (b[0] - a[0]) * t - self.corner_east) / self.mpp).astype(np.int64)
        rows = np.floor((self.corner_north - (a[1] + (b[1] - a[1]) * t)) / self.mpp).astype(np.int64)
        return rows, cols

    def inside(self, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> NDArray[np.bool_]:
        return (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])


@dataclass
class ObstacleLayer(Grid):
    """Obstacles the sonar met, on the map's grid: marks, ray-trace clearing, decay (Nav2's obstacle layer).

    Each cell holds the last time a sonar return marked it (``-inf``: never, or cleared). A scan marks the
    cell of every return short of the maximum range and clears the cells its ray crossed before it (to the
    reading less ``clear_short_m``, or to the maximum range when nothing came back). A mark not refreshed for
    ``lifetime_s`` is gone; ``occupied(now, within_s)`` gives the cells marked in a recent window.
    """

    lifetime_s: float = 30.0
    clear_short_m: float = 0.3
    seen: NDArray[np.float64] = field(init=False)
    version: int = 0

    def __post_init__(self) -> None:
        self.seen = np.full(self.shape, -np.inf)

    def mark(self, x: float, y: float, now_s: float, radius_m: float = 0.0) -> bool:
        """Mark a disc (a single cell for radius 0) as seen occupied at ``now_s``; False if off the map."""
        where = self.cell(x, y)
        if where is None:
            return False
        row, col = where
        reach = max(1, round(radius_m / self.mpp)) if radius_m > 0.0 else 0
        r0, c0 = max(0, row - reach), max(0, col - reach)
        rr, cc = np.ogrid[r0 : min(self.shape[0], row + reach + 1), c0 : min(self.shape[1], col + reach + 1)]
        window = self.seen[r0 : r0 + rr.shape[0], c0 : c0 + cc.shape[1]]
        window[(rr - row) ** 2 + (cc - col) ** 2 <= reach**2] = now_s
        self.version += 1
        return True

    def clear_ray(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        """Clear the cells the segment a-b crosses (sampled at half a pixel)."""
        rows, cols = self.samples(a, b, self.mpp / 2)
        inside = self.inside(rows, cols)
        rows, cols = rows[inside], cols[inside]
        hit = np.isfinite(self.seen[rows, cols])
        if hit.any():
            self.seen[rows[hit], cols[hit]] = -np.inf
            self.version += 1

    def scan(
        self,
        pose: tuple[float, float, float],
        ranges: list[float],
        angles: list[float],
        max_range_m: float,
        now_s: float,
        *,
        offset_m: float = 0.0,
        ignore: list[tuple[float, float]] | None = None,
        ignore_m: float = 0.0,
    ) -> None:
        """Clear along every ray, then mark every return (rangers ``offset_m`` out from the centre on their
        bearing); returns within ``ignore_m`` of a point of ``ignore`` (the mission's cones) are not marked."""
        x, y, yaw = pose
        hits = []
        for r, beta in zip(ranges, angles, strict=True):
            heading = yaw + beta
            c, s = math.cos(heading), math.sin(heading)
            ox, oy = x + offset_m * c, y + offset_m * s
            free_to = max_range_m if r >= max_range_m else max(0.0, r - self.clear_short_m)
            if free_to > 0.0:
                self.clear_ray((ox, oy), (ox + free_to * c, oy + free_to * s))
            if r < max_range_m:
                hits.append((ox + r * c, oy + r * s))
        for hx, hy in hits:
            if ignore and any(math.dist((hx, hy), p) < ignore_m for p in ignore):
                continue
            self.mark(hx, hy, now_s)

    def occupied(self, now_s: float, within_s: float | None = None) -> NDArray[np.bool_]:
        """Cells marked within the last ``within_s`` (default: the lifetime)."""
        window = self.lifetime_s if within_s is None else min(within_s, self.lifetime_s)
        return self.seen >= now_s - window

    def marked(self) -> int:
        """How many cells hold a mark (of any age)."""
        return int(np.isfinite(self.seen).sum())

    def clear(self) -> None:
        self.seen[:] = -np.inf
        self.version += 1


@dataclass
class CostMap:
    """Obstacles, the local layer, the hard configuration space and the soft cost of one map."""

    geomap: GeoMap
    inflation_m: float
    clearance: Clearance = NO_CLEARANCE
    lifetime_s: float = 30.0
    berth_m: float = 0.0
    free: NDArray[np.bool_] = field(init=False)
    clearance_m: NDArray[np.float32] = field(init=False)
    cost: NDArray[np.float32] = field(init=False)
    """Cost per metre of every free pixel (inf where not free)."""
    cache: dict[str, Any] = field(default_factory=dict)
    """What planners derive from the cost (keyed by ``version``, which every change of the cost bumps)."""

    def __post_init__(self) -> None:
        self.static = self.geomap.obstacles()
        self.mpp = self.geomap.metres_per_pixel
        self.corner_east = self.geomap.corner_east_m
        self.corner_north = self.geomap.corner_north_m
        self.rows, self.cols = self.static.shape
        self.grid = Grid(self.static.shape, self.mpp, self.corner_east, self.corner_north)
        self.layer = ObstacleLayer(self.static.shape, self.mpp, self.corner_east, self.corner_north, self.lifetime_s)
        self.local: NDArray[np.bool_] = np.zeros(self.static.shape, bool)
        self.version = 0
        self._rebuild()

    def _distance(self, occupied: NDArray[np.bool_]) -> NDArray[np.float32]:
        # distance of every pixel centre to the nearest occupied pixel, metres
        distance = cv2.distanceTransform((~occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        return (distance * np.float32(self.mpp)).astype(np.float32)

    def _rebuild(self) -> None:
        self.clearance_m = self._distance(self.static | self.local)
        self.free = self.clearance_m > self.inflation_m
        self._labels: NDArray[np.int32] | None = None
        self._soft()

    def _soft(self) -> None:
        c = self.clearance
        beyond = np.maximum(self.clearance_m - np.float32(self.inflation_m + self.berth_m), np.float32(0.0))
        extra = np.where(beyond < c.reach_m, np.float32(c.weight) * np.exp(np.float32(-c.scaling_per_m) * beyond), 0.0)
        self.cost = np.where(self.free, np.float32(1.0) + extra.astype(np.float32), np.float32(np.inf))
        self.version += 1

    def set_berth(self, berth_m: float, *, step_m: float = 0.1) -> bool:
        """Widen (or narrow) the berth the soft cost keeps; recomputed only for a change of ``step_m`` or more."""
        berth_m = max(0.0, berth_m)
        if abs(berth_m - self.berth_m) < step_m:
            return False
        self.berth_m = berth_m
        self._soft()
        return True

    def components(self) -> NDArray[np.int32]:
        """Labels of the 8-connected regions of free space (0: not free), computed once per rebuild."""
        if self._labels is None:
            self._labels = _label(self.free)
        return self._labels

    # ------------------------------------------------------------------ queries

    def pixel(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, col) of the pixel holding ENU (x, y), or None off the map."""
        return self.grid.cell(x, y)

    def is_free(self, x: float, y: float) -> bool:
        """Whether the robot's centre may be at ENU (x, y)."""
        where = self.grid.cell(x, y)
        return where is not None and bool(self.free[where])

    def in_obstacle(self, x: float, y: float) -> bool:
        """Whether ENU (x, y) is inside an obstacle itself (not only its inflation), or off the map."""
        where = self.pixel(x, y)
        return where is None or bool(self.static[where] or self.local[where])

    def nearest_free(self, x: float, y: float, within_m: float) -> tuple[float, float] | None:
        """The free pixel centre nearest to (x, y) within ``within_m``, or None."""
        where = self.pixel(x, y)
        if where is None:
            return None
        row, col = where
        reach = math.ceil(within_m / self.mpp)
        r0, r1 = max(0, row - reach), min(self.rows, row + reach + 1)
        c0, c1 = max(0, col - reach), min(self.cols, col + reach + 1)
        window = self.free[r0:r1, c0:c1]
        if not window.any():
            return None
        rr, cc = np.nonzero(window)
        d2 = (rr + r0 - row) ** 2 + (cc + c0 - col) ** 2
        k = int(np.argmin(d2))
        if math.sqrt(float(d2[k])) * self.mpp > within_m:
            return None
        return self.centre(int(rr[k] + r0), int(cc[k] + c0))

    def centre(self, row: int, col: int) -> tuple[float, float]:
        """ENU of a pixel's centre."""
        return self.corner_east + (col + 0.5) * self.mpp, self.corner_north - (row + 0.5) * self.mpp

    def segment_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """Whether the straight segment a-b stays in free space (sampled at a third of a pixel)."""
        rows, cols = self.grid.samples(a, b, self.mpp / 3)
        if not self.grid.inside(rows, cols).all():
            return False
        return bool(self.free[rows, cols].all())

    def segment_cost(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """The soft cost of driving the straight segment a-b (inf if it leaves free space)."""
        rows, cols = self.grid.samples(a, b, self.mpp / 3)
        if not self.grid.inside(rows, cols).all():
            return math.inf
        costs = self.cost[rows, cols]
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        return float(costs.mean()) * length

    # ------------------------------------------------------------------ the local layer

    def add_obstacle(self, x: float, y: float, radius_m: float, now_s: float = 0.0) -> bool:
        """Mark a disc obstacle in the local layer; False if it is off the map."""
        if not self.layer.mark(x, y, now_s, radius_m):
            return False
        self.refresh(now_s)
        return True

    def refresh(self, now_s: float, within_s: float | None = None) -> bool:
        """Take the local layer's marks of the last ``within_s`` (default: their lifetime) into the
        configuration space; True if it changed."""
        local = self.layer.occupied(now_s, within_s)
        if np.array_equal(local, self.local):
            return False
        self.local = local
        self._rebuild()
        return True

    def clear_local(self) -> None:
        """Forget every obstacle met on the way."""
        self.layer.clear()
        if self.local.any():
            self.local = np.zeros(self.static.shape, bool)
            self._rebuild()


def _label(free: NDArray[np.bool_]) -> NDArray[np.int32]:
    _count, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=8)
    return labels.astype(np.int32)
