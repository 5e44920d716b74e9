"""Cone detection as the paper's Section 5.4 gives it, step by step.

1. Erosion, median and dilation (3x3 each) smooth the segments and remove
   bright spots. A full-frame search looks only below ``horizon_margin_px``
   above the horizon: a cone stands on the ground, so its top is at most
   its height above the ground, which on flat ground is at the horizon
   for a camera mounted as high as the cone; the margin covers pitch.
2. CIELAB (OpenCV's 8-bit scale).
3. The colour similarity of Algorithm 1, precomputed off-line as one
   256-entry table per channel (the similarity is a product of per-channel
   terms), applied with ``cv2.LUT``.
4. Seeds: pixels with similarity above t_h; one region grown per connected
   group of seeds.
5. Region growing: a neighbour joins when its colour is within t_e of the
   pixel it touches and its similarity is above t_g. Implemented with
   OpenCV's flood fill in neighbour-relative mode over a mask that bars
   pixels at or below t_g; its colour test is per channel (Chebyshev), the
   paper's is Euclidean: within t_e per channel is within sqrt(3) t_e.
6. The reflective band of an 18 inch cone splits it in two segments; a
   segment directly above another, centred on it and narrower, is merged.
   A body without its top is accepted only far away (``body_min_distance_m``),
   where the top is too small to segment: near, it is some other orange thing.
7. Shape: the segment is turned onto its principal axes, a line is
   regressed to its left and to its right edge, and it is a cone when the
   angle between them and its height-to-width ratio fit an 18 inch cone.
8. Distance a priori by Eq. 26 (H / tan of the segment's vertical field of
   view), corrected by a quadratic regression (``magellan vision
   calibrate``), rejected beyond 15 m; bearing from the column.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from services.vision.settings import Bounds, Similarity, VisionTable

Image = NDArray[np.uint8]


def channel_similarity(value: float, b: Bounds) -> float:
    """Algorithm 1, ChannelSimilarity."""
    if value < b.min:
        return 0.0
    if value < b.min_optimal:
        return (value - b.min) / (b.min_optimal - b.min)
    if value < b.max_optimal:
        return 1.0
    if value < b.max:
        return 1.0 - (value - b.max_optimal) / (b.max - b.max_optimal)
    return 0.0


def color_similarity(L: float, a: float, b: float, s: Similarity) -> float:
    """Algorithm 1, ColorSimilarity: the product of the three channel similarities."""
    return channel_similarity(L, s.L) * channel_similarity(a, s.a) * channel_similarity(b, s.b)


def lookup_tables(s: Similarity) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Algorithm 1 precomputed off-line for every 8-bit value of each channel."""
    return tuple(  # type: ignore[return-value]
        np.array([channel_similarity(v, bounds) for v in range(256)], np.float32) for bounds in (s.L, s.a, s.b)
    )


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of the frames (from ``CameraFrameHeader``)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Detection:
    """An accepted cone: image box, shape figures and position relative to the camera."""

    box: tuple[int, int, int, int]
    """x, y, width, height in full-frame pixels."""
    pixels: int
    angle_deg: float
    ratio: float
    prior_m: float
    """Eq. 26's a priori forward distance."""
    forward_m: float
    bearing_rad: float
    """Left positive."""
    whole: bool = True
    """The cone with its top (False: its body below the band only)."""

    @property
    def distance_m(self) -> float:
        return self.forward_m / math.cos(self.bearing_rad)

    @property
    def left_m(self) -> float:
        return self.forward_m * math.tan(self.bearing_rad)


@dataclass
class Segment:
    """A grown region: its pixel coordinates in the processed image."""

    ys: NDArray[np.intp]
    xs: NDArray[np.intp]

    def box(self) -> tuple[int, int, int, int]:
        x0, x1 = int(self.xs.min()), int(self.xs.max())
        y0, y1 = int(self.ys.min()), int(self.ys.max())
        return x0, y0, x1 - x0 + 1, y1 - y0 + 1


KERNEL3 = np.ones((3, 3), np.uint8)


def _slope(x: NDArray[np.int64], y: NDArray[np.float64]) -> float:
    """Least-squares slope of y on x (the regressed edge line)."""
    xm = x - x.mean()
    return float((xm * (y - y.mean())).sum() / (xm * xm).sum())


class Detector:
    """Runs steps 1-8 on a frame or a region of interest of it."""

    def __init__(self, table: VisionTable) -> None:
        self.table = table
        self.luts = lookup_tables(table.similarity)
        self.coefficients = {True: table.distance_coefficients, False: table.body_distance_coefficients}

    def preprocess(self, bgr: Image) -> Image:
        """Step 1."""
        out = cv2.erode(bgr, KERNEL3)
        out = cv2.medianBlur(out, 3)
        return np.asarray(cv2.dilate(out, KERNEL3), np.uint8)

    def similarity(self, lab: Image) -> NDArray[np.float32]:
        """Step 3 on a Lab image."""
        L, a, b = cv2.split(lab)
        s = cv2.LUT(L, self.luts[0])
        s = cv2.multiply(s, cv2.LUT(a, self.luts[1]))
        return np.asarray(cv2.multiply(s, cv2.LUT(b, self.luts[2])), np.float32)

    def segments(self, lab: Image, similarity: NDArray[np.float32]) -> list[Segment]:
        """Steps 4 and 5: seeds, then region growing from one seed of each seed group."""
        seg = self.table.segmentation
        seeds = (similarity > seg.t_h).astype(np.uint8)
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(seeds, connectivity=8)
        if count <= 1:
            return []
        areas = stats[1:, cv2.CC_STAT_AREA]
        order = np.argsort(-areas)[: min(seg.max_seeds, 250, int((areas >= seg.min_seed_pixels).sum()))] + 1
        rows, cols = similarity.shape
        mask = np.zeros((rows + 2, cols + 2), np.uint8)
        mask[1:-1, 1:-1][similarity <= seg.t_g] = 1
        tolerance = (seg.t_e * 255.0,) * 3
        grown: list[int] = []
        rects: list[Sequence[int]] = []
        limit = min(seg.max_seeds, 250)

        def fill(sx: int, sy: int) -> None:
            value = 2 + len(grown)
            flags = 4 | cv2.FLOODFILL_MASK_ONLY | (value << 8)
            rects.append(cv2.floodFill(lab, mask, (sx, sy), (0, 0, 0), tolerance, tolerance, flags)[3])
            grown.append(value)

        for component in order:
            if len(grown) >= limit:
                break
            x, y, w, h = stats[component, :4]
            gx, gy = centroids[component]
            cx, cy = int(gx), int(gy)
            if labels[cy, cx] == component:  # the centroid is a seed: grow from it (the usual case)
                if mask[cy + 1, cx + 1] == 0:
                    fill(cx, cy)
                if stats[component, cv2.CC_STAT_AREA] < 10:
                    continue
            # grow from the seed nearest the centroid (edge pixels are blended with the background), and
            # again from a seed the region did not reach (a colour edge inside the group), a few times at most
            wy, wx = np.nonzero(labels[y : y + h, x : x + w] == component)
            for _ in range(4 if len(wy) >= 10 else 1):
                open_seeds = mask[wy + y + 1, wx + x + 1] == 0
                if not open_seeds.any() or len(grown) >= limit:
                    break
                wy, wx = wy[open_seeds], wx[open_seeds]
                nearest = int(np.argmin((wx + x - gx) ** 2 + (wy + y - gy) ** 2))
                fill(int(x + wx[nearest]), int(y + wy[nearest]))
        out = []
        inner = mask[1:-1, 1:-1]
        for value, (rx, ry, rw, rh) in zip(grown, rects, strict=True):
            ys, xs = np.nonzero(inner[ry : ry + rh, rx : rx + rw] == value)
            if len(ys) >= seg.min_pixels:
                out.append(Segment(ys + ry, xs + rx))
        return out

    @staticmethod
    def merge(segments: list[Segment]) -> list[tuple[Segment, bool]]:
        """Step 6: join each cone body to its top across the reflective band; (segment, whole cone?).

        A top is a segment directly above a body: centred on it (within a
        quarter of its width), at most 0.7 of its width, not taller than it,
        and no further above it than its own height (the band is 0.1 m of the
        cone's 0.457).
        """
        segments = sorted(segments, key=lambda s: -len(s.ys))
        boxes = [s.box() for s in segments]
        used: set[int] = set()
        out: list[tuple[Segment, bool]] = []
        for i, body in enumerate(segments):
            if i in used:
                continue
            bx, by, bw, bh = boxes[i]
            top_index = None
            for j, (tx, ty, tw, th) in enumerate(boxes):
                if j == i or j in used:
                    continue
                gap = by - (ty + th)
                centred = abs((tx + tw / 2) - (bx + bw / 2)) <= 0.25 * bw + 1
                if centred and tw <= 0.7 * bw + 1 and th <= bh + 1 and -1 <= gap <= bh:
                    top_index = j
                    break
            used.add(i)
            if top_index is None:
                out.append((body, False))
                continue
            used.add(top_index)
            top = segments[top_index]
            out.append((Segment(np.concatenate((body.ys, top.ys)), np.concatenate((body.xs, top.xs))), True))
        return out

    def shape(self, segment: Segment, whole: bool = True) -> tuple[bool, float, float]:
        """Step 7: (accepted, angle between the edge lines in degrees, height over base width).

        ``whole``: the segment is the cone with its top; otherwise its body
        below the band (height to width 0.8 instead of 1.6). The angle of two
        lines regressed to a segment under 24 pixels tall is mostly
        pixelation, so there only the ratio is checked.
        """
        sh = self.table.shape
        ys, xs = segment.ys.astype(np.float64), segment.xs.astype(np.float64)
        cy, cx = ys.mean(), xs.mean()
        cov = np.cov(np.vstack((xs - cx, ys - cy)))
        _eigen, vectors = np.linalg.eigh(cov)
        # the principal axis nearer the image's vertical: a cone's body alone is wider than tall
        upright = vectors[:, int(np.argmax(np.abs(vectors[1, :])))]
        tilt = math.atan2(upright[0], upright[1])  # its angle from the vertical
        if abs(tilt) > math.pi / 2:
            tilt -= math.copysign(math.pi, tilt)
        c, s = math.cos(tilt), math.sin(tilt)
        # turn so that the major axis is vertical
        u = c * (xs - cx) - s * (ys - cy)
        v = s * (xs - cx) + c * (ys - cy)
        rows = np.round(v).astype(np.int64)
        order = np.argsort(rows)
        rows, u = rows[order], u[order]
        unique, starts = np.unique(rows, return_index=True)
        if len(unique) < 4:
            return False, 0.0, 0.0
        left = np.minimum.reduceat(u, starts)
        right = np.maximum.reduceat(u, starts)
        m_left, m_right = _slope(unique, left), _slope(unique, right)
        angle = math.degrees(math.atan(m_right) - math.atan(m_left))  # positive when it widens downward
        height = float(unique[-1] - unique[0] + 1)
        base = float(np.max(right - left) + 1)
        ratio = height / base
        expected = (sh.height_m if whole else sh.band_bottom_m) / sh.base_width_m
        ratio_ok = sh.min_ratio * expected <= ratio <= sh.max_ratio * expected
        angle_ok = height < 24 or sh.min_angle_deg <= angle <= sh.max_angle_deg
        return ratio_ok and angle_ok, angle, ratio

    def distance(self, height_px: float, camera: Camera, whole: bool = True) -> tuple[float, float]:
        """Step 8: Eq. 26's a priori forward distance and its quadratic correction.

        H is the cone's height, or the height of its body below the band when
        the top was not found.
        """
        field_of_view = height_px * (2.0 * math.atan(camera.height / (2.0 * camera.fy)) / camera.height)
        shape = self.table.shape
        prior = (shape.height_m if whole else shape.band_bottom_m) / math.tan(field_of_view)
        c0, c1, c2 = self.coefficients[whole]
        return prior, c0 + c1 * prior + c2 * prior * prior

    def detect(self, bgr: Image, camera: Camera, roi: tuple[int, int, int, int] | None = None) -> list[Detection]:
        """Cones in ``bgr`` (or in its ``roi`` = x, y, w, h), nearest first."""
        ox = oy = 0
        scale = 1.0
        image = bgr
        if roi is None:
            oy = max(0, int(camera.cy) - self.table.segmentation.horizon_margin_px)
            image = bgr[oy:]
        else:
            x, y, w, h = roi
            image = bgr[y : y + h, x : x + w]
            ox, oy = x, y
            limit = self.table.tracking.roi_max_pixels
            if w * h > limit:
                scale = math.sqrt(limit / (w * h))
                size = (max(1, int(w * scale)), max(1, int(h * scale)))
                image = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_LINEAR), np.uint8)
        processed = self.preprocess(image)
        lab = np.asarray(cv2.cvtColor(processed, cv2.COLOR_BGR2LAB), np.uint8)
        found = []
        for segment, whole in self.merge(self.segments(lab, self.similarity(lab))):
            accepted, angle, ratio = self.shape(segment, whole)
            if not accepted:
                continue
            bx, by, bw, bh = segment.box()
            box = (ox + int(bx / scale), oy + int(by / scale), max(1, round(bw / scale)), max(1, round(bh / scale)))
            prior, forward = self.distance(box[3], camera, whole)
            if not 0.0 < forward <= self.table.tracking.max_distance_m:
                continue
            if not whole and forward < self.table.shape.body_min_distance_m:
                continue  # this near, a cone's top is big enough to be found: an orange thing, not a cone
            centre = box[0] + box[2] / 2.0
            bearing = math.atan((camera.cx - centre) / camera.fx)
            found.append(Detection(box, len(segment.ys), angle, ratio, prior, forward, bearing, whole))
        return sorted(found, key=lambda d: d.forward_m)
