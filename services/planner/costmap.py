"""The configuration space: the map's obstacles and those met on the way, inflated by the robot.

The map image marks obstacles dark (``MapGeoreference.obstacle_threshold``).
Obstacles reported during a run (the local layer) are drawn as discs on a
layer of their own, so they can be cleared without touching the map. The
configuration space is free where no obstacle pixel lies within the robot's
radius plus a margin: an exact Euclidean distance transform (OpenCV), so
the inflation is a true disc, not a square.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from services.common.geomap import GeoMap


@dataclass
class CostMap:
    """Obstacles, the local layer and the configuration space of one map."""

    geomap: GeoMap
    inflation_m: float
    local: NDArray[np.uint8] = field(init=False)
    free: NDArray[np.bool_] = field(init=False)
    clearance_m: NDArray[np.float32] = field(init=False)
    obstacles_added: list[tuple[float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.static = self.geomap.obstacles()
        self.local = np.zeros(self.static.shape, dtype=np.uint8)
        self.mpp = self.geomap.metres_per_pixel
        self.corner_east = self.geomap.corner_east_m
        self.corner_north = self.geomap.corner_north_m
        self.rows, self.cols = self.static.shape
        self._rebuild()

    def _rebuild(self) -> None:
        occupied = self.static | (self.local > 0)
        # distance of every pixel centre to the nearest occupied pixel, metres
        distance = cv2.distanceTransform((~occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        self.clearance_m = distance.astype(np.float32) * np.float32(self.mpp)
        self.free = self.clearance_m > self.inflation_m
        self._labels: NDArray[np.int32] | None = None

    def components(self) -> NDArray[np.int32]:
        """Labels of the 8-connected regions of free space (0: not free), computed once per rebuild."""
        if self._labels is None:
            _count, labels = cv2.connectedComponents(self.free.astype(np.uint8), connectivity=8)
            self._labels = labels.astype(np.int32)
        return self._labels

    # ------------------------------------------------------------------ queries

    def pixel(self, x: float, y: float) -> tuple[int, int] | None:
        """(row, col) of the pixel holding ENU (x, y), or None off the map."""
        col = math.floor((x - self.corner_east) / self.mpp)
        row = math.floor((self.corner_north - y) / self.mpp)
        if 0 <= row < self.rows and 0 <= col < self.cols:
            return row, col
        return None

    def is_free(self, x: float, y: float) -> bool:
        """Whether the robot's centre may be at ENU (x, y)."""
        col = math.floor((x - self.corner_east) / self.mpp)
        row = math.floor((self.corner_north - y) / self.mpp)
        return 0 <= row < self.rows and 0 <= col < self.cols and bool(self.free[row, col])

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
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        steps = max(1, math.ceil(length / (self.mpp / 3)))
        t = np.linspace(0.0, 1.0, steps + 1)
        xs = a[0] + (b[0] - a[0]) * t
        ys = a[1] + (b[1] - a[1]) * t
        cols = np.floor((xs - self.corner_east) / self.mpp).astype(np.int64)
        rows = np.floor((self.corner_north - ys) / self.mpp).astype(np.int64)
        inside = (rows >= 0) & (rows < self.rows) & (cols >= 0) & (cols < self.cols)
        if not inside.all():
            return False
        return bool(self.free[rows, cols].all())

    # ------------------------------------------------------------------ the local layer

    def add_obstacle(self, x: float, y: float, radius_m: float) -> bool:
        """Draw a disc obstacle into the local layer; False if it is off the map."""
        where = self.pixel(x, y)
        if where is None:
            return False
        row, col = where
        cv2.circle(self.local, (col, row), max(1, round(radius_m / self.mpp)), 255, thickness=-1)
        self.obstacles_added.append((x, y, radius_m))
        self._rebuild()
        return True

    def clear_local(self) -> None:
        """Forget every obstacle met on the way."""
        self.local[:] = 0
        self.obstacles_added.clear()
        self._rebuild()
