"""The forward camera: a pinhole renderer of the world, JPEG-encoded like a real camera's frames.

Flat-shaded and painter-ordered (far to near): sky and ground, map walls and
hidden obstacles as vertical faces, cones as orange trapezoids with their
white reflective band at the real size of an 18 inch cone. Lighting (day,
dusk, night with the rover's headlight), sensor noise and horizontal motion
blur while turning make the detector's life realistic. Everything is drawn
with OpenCV polygon fills so a frame costs a few milliseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from schemas.base import Header
from schemas.messages import CameraFrameHeader
from services.simulator.world import CONE_HEIGHT_M, World

CONE_ORANGE_RGB = (255, 96, 16)
CONE_BAND_RGB = (245, 245, 240)
CONE_BASE_WIDTH_M = 0.28
CONE_TOP_WIDTH_M = 0.05
BAND_M = (0.22, 0.32)
"""Height of the reflective collar on an 18 inch cone, m."""
WALL_HEIGHT_M = 1.5
WALL_RGB = (120, 116, 108)
DRAW_RANGE_M = 45.0
NEAR_M = 0.15
EXPOSURE_S = 1.0 / 30.0

LIGHT = {"day": 1.0, "dusk": 0.55, "night": 0.16}
SKY = {
    "day": ((150, 190, 235), (205, 225, 245)),
    "dusk": ((70, 60, 95), (205, 165, 150)),  # a weakly coloured glow: a dusk sky is bright, not cone orange
    "night": ((6, 8, 18), (18, 20, 30)),
}
GROUND = {
    "day": ((95, 120, 70), (70, 95, 50)),
    "dusk": ((55, 60, 45), (40, 45, 32)),
    "night": ((12, 14, 10), (8, 9, 7)),
}


def _bgr(rgb: tuple[int, int, int], factor: float) -> tuple[int, int, int]:
    r, g, b = (min(255, int(c * factor)) for c in rgb)
    return (b, g, r)


@dataclass
class Face:
    """A flat vertical quad in the world: segment (a, b) from z0 to z1."""

    a: tuple[float, float]
    b: tuple[float, float]
    z0: float
    z1: float
    rgb: tuple[int, int, int]


class Camera:
    """Renders frames of a ``World`` from the rover's pose."""

    def __init__(
        self,
        world: World,
        *,
        width_px: int,
        height_px: int,
        fx_px: float,
        mount_height_m: float,
        lighting: str,
        noise_sigma: float,
        jpeg_quality: int,
        rng: np.random.Generator,
    ) -> None:
        self.world, self.width, self.height = world, width_px, height_px
        self.fx = self.fy = fx_px
        self.cx, self.cy = width_px / 2.0, height_px / 2.0
        self.mount_height_m, self.lighting = mount_height_m, lighting
        self.quality = jpeg_quality
        self.rng = rng
        self.background = self._background()
        # a real sensor is never noiseless, and no two of its frames are the same bytes (vision takes repeated
        # frames for a frozen camera): at least 1 grey level of noise, the patterns taken in turn
        self.noise = [self._noise(max(1.0, noise_sigma)) for _ in range(4)]
        self.frames = 0
        faces = [
            Face(a, b, 0.0, WALL_HEIGHT_M, WALL_RGB)
            for outline in world.walls
            for a, b in zip(outline, outline[1:] + outline[:1], strict=True)
        ]
        for obstacle in world.obstacles:
            ring = obstacle.outline
            faces += [
                Face(a, b, 0.0, obstacle.height_m, obstacle.colour_rgb)
                for a, b in zip(ring, ring[1:] + ring[:1], strict=True)
            ]
        self.faces = faces
        self._face_mid = np.array([((f.a[0] + f.b[0]) / 2, (f.a[1] + f.b[1]) / 2) for f in faces]).reshape(-1, 2)

    def header(self, stamp_ns: int) -> CameraFrameHeader:
        """The attachment describing frames of this camera."""
        return CameraFrameHeader(
            header=Header(stamp_ns=stamp_ns, frame_id="camera"),
            width_px=self.width,
            height_px=self.height,
            fx_px=self.fx,
            fy_px=self.fy,
            cx_px=self.cx,
            cy_px=self.cy,
            mount_height_m=self.mount_height_m,
        )

    def _background(self) -> NDArray[np.uint8]:
        image = np.empty((self.height, self.width, 3), np.uint8)
        horizon = int(self.cy)
        for rows, (top, bottom) in (
            (range(horizon), SKY[self.lighting]),
            (range(horizon, self.height), GROUND[self.lighting]),
        ):
            n = max(1, len(rows) - 1)
            for i, row in enumerate(rows):
                t = i / n
                rgb = tuple(int(top[k] * (1 - t) + bottom[k] * t) for k in range(3))
                image[row, :] = rgb[::-1]
        return image

    def _noise(self, sigma: float) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        field = self.rng.normal(0.0, sigma, size=(self.height, self.width, 1)).repeat(3, axis=2)
        return np.clip(field, 0, 255).astype(np.uint8), np.clip(-field, 0, 255).astype(np.uint8)

    def _light(self, distance_m: float) -> float:
        base = LIGHT[self.lighting]
        if self.lighting == "night":  # the rover's headlight
            base += 0.75 * math.exp(-distance_m / 10.0)
        return min(1.0, base)

    def _to_camera(self, x: float, y: float, pose: tuple[float, float, float]) -> tuple[float, float]:
        px, py, yaw = pose
        dx, dy = x - px, y - py
        c, s = math.cos(yaw), math.sin(yaw)
        return dx * c + dy * s, -dx * s + dy * c  # forward, left

    def _project(self, forward: float, left: float, z: float) -> tuple[float, float]:
        return self.cx - self.fx * left / forward, self.cy - self.fy * (z - self.mount_height_m) / forward

    def render(self, pose: tuple[float, float, float], yaw_rate_rps: float = 0.0) -> NDArray[np.uint8]:
        """A BGR frame seen from ``pose`` = (x, y, yaw) of the camera, ENU."""
        image = self.background.copy()
        px, py, _yaw = pose
        items: list[tuple[float, object]] = []
        if len(self.faces):
            near = np.hypot(self._face_mid[:, 0] - px, self._face_mid[:, 1] - py) < DRAW_RANGE_M
            for index in np.flatnonzero(near):
                face = self.faces[index]
                fa = self._to_camera(*face.a, pose)
                fb = self._to_camera(*face.b, pose)
                if fa[0] < NEAR_M and fb[0] < NEAR_M:
                    continue
                items.append((max(fa[0], fb[0]), ("face", face, fa, fb)))
        for cone in self.world.cones:
            forward, left = self._to_camera(cone.x_m, cone.y_m, pose)
            if NEAR_M < forward < DRAW_RANGE_M and abs(left) < forward * self.cx / self.fx + 1.0:
                items.append((forward, ("cone", forward, left)))
        items.sort(key=lambda item: -item[0])
        for _depth, item in items:
            if item[0] == "face":  # type: ignore[index]
                _, face, fa, fb = item  # type: ignore[misc]
                self._draw_face(image, face, fa, fb)
            else:
                _, forward, left = item  # type: ignore[misc]
                self._draw_cone(image, forward, left)
        noise_up, noise_down = self.noise[self.frames % len(self.noise)]
        self.frames += 1
        cv2.add(image, noise_up, dst=image)
        cv2.subtract(image, noise_down, dst=image)
        blur_px = int(abs(yaw_rate_rps) * EXPOSURE_S * self.fx)
        if blur_px >= 2:
            cv2.blur(image, (min(blur_px, 25), 1), dst=image)
        return image

    def _draw_face(
        self, image: NDArray[np.uint8], face: Face, fa: tuple[float, float], fb: tuple[float, float]
    ) -> None:
        (f1, l1), (f2, l2) = fa, fb
        if f1 < NEAR_M or f2 < NEAR_M:  # clip the face at the near plane
            t = (NEAR_M - f1) / (f2 - f1)
            clipped = (NEAR_M, l1 + t * (l2 - l1))
            if f1 < NEAR_M:
                f1, l1 = clipped
            else:
                f2, l2 = clipped
        points = [
            self._project(f1, l1, face.z0),
            self._project(f2, l2, face.z0),
            self._project(f2, l2, face.z1),
            self._project(f1, l1, face.z1),
        ]
        polygon = np.array(points, dtype=np.float64)
        polygon = np.clip(polygon, -4 * self.width, 4 * self.width).astype(np.int32)
        cv2.fillConvexPoly(image, polygon, _bgr(face.rgb, self._light(min(f1, f2))), lineType=cv2.LINE_8)

    def _draw_cone(self, image: NDArray[np.uint8], forward: float, left: float) -> None:
        light = self._light(forward)
        col = self.cx - self.fx * left / forward
        scale = self.fx / forward

        def row(z: float) -> float:
            return self.cy - self.fy * (z - self.mount_height_m) / forward

        def half_width(z: float) -> float:
            width = CONE_BASE_WIDTH_M + (CONE_TOP_WIDTH_M - CONE_BASE_WIDTH_M) * z / CONE_HEIGHT_M
            return width / 2 * scale

        def band(z0: float, z1: float, colour: tuple[int, int, int]) -> None:
            quad = np.array(
                [
                    (col - half_width(z0), row(z0)),
                    (col + half_width(z0), row(z0)),
                    (col + half_width(z1), row(z1)),
                    (col - half_width(z1), row(z1)),
                ]
            )
            cv2.fillConvexPoly(image, np.round(quad).astype(np.int32), colour, lineType=cv2.LINE_AA)

        orange = _bgr(CONE_ORANGE_RGB, light)
        band(0.0, CONE_HEIGHT_M, orange)
        band(BAND_M[0], BAND_M[1], _bgr(CONE_BAND_RGB, min(1.0, light * (1.6 if self.lighting == "night" else 1.0))))

    def encode(self, image: NDArray[np.uint8]) -> bytes:
        """JPEG bytes of a frame."""
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return bytes(data)
