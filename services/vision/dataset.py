"""A labelled test set drawn by the simulator's renderer, generated deterministically from a seed.

Each sample is a JPEG-decoded frame (what the camera key carries) with the
cones truly in view: forward and left distance from the camera, bearing.
Poses are drawn around the courses' cones at 1-16 m and +-25 degrees, in
day, dusk and night light, over the open field, the hidden-obstacle course
(an orange ball as a distractor, a dark trailer) and the built-in course
(walls, an orange bin); one frame in six looks away from every cone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from services.common.geomap import load_course
from services.simulator.camera import Camera as Renderer
from services.simulator.settings import COURSES, RobotParams
from services.simulator.world import World
from services.vision.detector import Camera

LIGHTS = ("day", "dusk", "night")
COURSE_FILES = ("open_field.toml", "hidden_obstacle.toml", "robogames.toml")


@dataclass(frozen=True)
class Truth:
    """A cone in the frame."""

    name: str
    forward_m: float
    left_m: float

    @property
    def distance_m(self) -> float:
        return math.hypot(self.forward_m, self.left_m)

    @property
    def bearing_rad(self) -> float:
        return math.atan2(self.left_m, self.forward_m)


@dataclass
class Sample:
    """One labelled frame."""

    image: NDArray[np.uint8]
    lighting: str
    course: str
    cones: list[Truth] = field(default_factory=list)


def camera_of(renderer: Renderer) -> Camera:
    return Camera(renderer.width, renderer.height, renderer.fx, renderer.fy, renderer.cx, renderer.cy)


def generate(count: int, *, seed: int = 0, lights: tuple[str, ...] = LIGHTS) -> tuple[list[Sample], Camera]:
    """``count`` labelled frames (spread evenly over lights and courses)."""
    rng = np.random.default_rng(seed)
    robot = RobotParams()
    worlds = []
    for name in COURSE_FILES:
        course, geomap = load_course(COURSES / name)
        worlds.append((name.removesuffix(".toml"), World(course, geomap, robot)))
    renderers = {
        (name, light): Renderer(
            world,
            width_px=robot.camera_width_px,
            height_px=robot.camera_height_px,
            fx_px=robot.camera_fx_px,
            mount_height_m=robot.camera_height_m,
            lighting=light,
            noise_sigma=3.0,
            jpeg_quality=robot.jpeg_quality,
            rng=rng,
        )
        for name, world in worlds
        for light in lights
    }
    samples = []
    half_fov = math.atan(robot.camera_width_px / 2 / robot.camera_fx_px)
    for k in range(count):
        light = lights[k % len(lights)]
        name, world = worlds[(k // len(lights)) % len(worlds)]
        renderer = renderers[(name, light)]
        cone = world.cones[int(rng.integers(len(world.cones)))]
        distance = float(rng.uniform(1.0, 16.0))
        bearing = float(rng.uniform(-math.radians(25), math.radians(25)))
        approach = float(rng.uniform(-math.pi, math.pi))
        x = cone.x_m - distance * math.cos(approach)
        y = cone.y_m - distance * math.sin(approach)
        yaw = approach - bearing
        if k % 6 == 5:
            yaw += math.pi  # looking away
        if not world.geomap.contains_enu(x, y) or world.geomap.obstacles()[_pixel(world, x, y)]:
            x, y = cone.x_m - 3.0, cone.y_m
        pose = (x, y, yaw)
        frame = renderer.render(pose)
        image = np.asarray(cv2.imdecode(np.frombuffer(renderer.encode(frame), np.uint8), cv2.IMREAD_COLOR), np.uint8)
        truths = []
        for other in world.cones:
            dx, dy = other.x_m - x, other.y_m - y
            forward = dx * math.cos(yaw) + dy * math.sin(yaw)
            left = -dx * math.sin(yaw) + dy * math.cos(yaw)
            if forward > 0.8 and abs(math.atan2(left, forward)) < half_fov - math.radians(2):
                truths.append(Truth(other.cone.name, forward, left))
        samples.append(Sample(image, light, name, truths))
    return samples, camera_of(renderers[(worlds[0][0], lights[0])])


def _pixel(world: World, x: float, y: float) -> tuple[int, int]:
    col, row = world.geomap.enu_to_pixel(x, y)
    rows, cols = world.geomap.shape
    return min(rows - 1, max(0, int(row))), min(cols - 1, max(0, int(col)))


def write(samples: list[Sample], directory: Path) -> None:
    """Save frames and a labels CSV (for looking at them, or for other tools)."""
    directory.mkdir(parents=True, exist_ok=True)
    lines = ["file,lighting,course,cone,forward_m,left_m"]
    for k, sample in enumerate(samples):
        name = f"frame{k:04d}.png"
        cv2.imwrite(str(directory / name), sample.image)
        lines += [f"{name},{sample.lighting},{sample.course},{t.name},{t.forward_m:.3f},{t.left_m:.3f}"
                  for t in sample.cones] or [f"{name},{sample.lighting},{sample.course},,,"]  # fmt: skip
    (directory / "labels.csv").write_text("\n".join(lines) + "\n")
