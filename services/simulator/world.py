"""The simulated world: map walls, hidden obstacles, cones, terrain and the rover, in pymunk.

Top-down 2-D rigid bodies in the course ENU frame (metres, x east, y
north). The rover is a dynamic box whose velocity is set every step from the
wheel speeds by Eq. 2 (with the terrain's slip), so pymunk only resolves
contacts: a wall stops the rover, a cone is touched. Map walls come from the
contours of the map image's obstacle pixels, so the simulator and the
planner see the same map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import pymunk

from schemas.files import CircleObstacle, Cone, Course, PolygonObstacle, TerrainPatch
from schemas.robot import RobotDescription
from services.common.geomap import GeoMap, geodetic_to_enu

ROBOT, WALL, OBSTACLE, CONE = 1, 2, 3, 4
CONE_RADIUS_M = 0.15
"""Base radius of an 18 inch traffic cone, m."""
CONE_HEIGHT_M = 0.46
TRACTION_G = 1.5
"""Most force the wheels can put on the ground, in multiples of the rover's weight (our choice)."""
COLLISION_DEBOUNCE_S = 1.0
"""Contacts with the same obstacle closer together than this are one collision (our choice)."""


@dataclass
class ConeBody:
    """A cone in the world, in ENU."""

    cone: Cone
    x_m: float
    y_m: float
    shape: pymunk.Shape


@dataclass
class Obstacle:
    """A hidden (unmapped) obstacle as the camera and sonar see it."""

    name: str
    outline: list[tuple[float, float]]
    height_m: float
    colour_rgb: tuple[int, int, int]


@dataclass
class Contacts:
    """Contacts of the rover that began during the last step."""

    cones: set[str] = field(default_factory=set)
    obstacles: set[str] = field(default_factory=set)
    impact_speed_mps: dict[str, float] = field(default_factory=dict)


def map_walls(geomap: GeoMap, *, simplify_px: float = 1.0) -> list[list[tuple[float, float]]]:
    """Closed outlines (ENU) of the map's obstacle regions, from the image contours."""
    mask = geomap.obstacles().astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    outlines = []
    for contour in contours:
        approx = cv2.approxPolyDP(contour, simplify_px, closed=True).reshape(-1, 2).astype(np.float64)
        if len(approx) < 2:
            continue
        # contour points are pixel indices; +0.5 puts them on pixel centres
        xs, ys = geomap.pixel_to_enu(approx[:, 0] + 0.5, approx[:, 1] + 0.5)
        outlines.append(list(zip(xs.tolist(), ys.tolist(), strict=True)))
    return outlines


def _polygon_contains(vertices: list[tuple[float, float]], x: float, y: float) -> bool:
    inside = False
    n = len(vertices)
    for i in range(n):
        x1, y1 = vertices[i]
        x2, y2 = vertices[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


class World:
    """pymunk space with the course and the rover."""

    def __init__(self, course: Course, geomap: GeoMap, rover: RobotDescription) -> None:
        self.course, self.geomap = course, geomap
        body, bumper = rover.body, rover.bumper
        self.space = pymunk.Space()
        self.space.iterations = 10
        self.contacts = Contacts()
        self.touching: set[str] = set()
        """Names of everything the rover touches now."""
        self.now_s = 0.0
        self._last_touch_s: dict[str, float] = {}
        self._names: dict[int, str] = {}
        self.walls = map_walls(geomap)
        for outline in self.walls:
            self._add_outline(outline, WALL, "map")
        self.obstacles: list[Obstacle] = []
        for item in course.obstacles:
            self._add_obstacle(item)
        self.cones: list[ConeBody] = []
        for cone in course.mission.cones:
            x, y = geodetic_to_enu(cone.position.latitude_deg, cone.position.longitude_deg, course.origin)
            shape = pymunk.Circle(self.space.static_body, CONE_RADIUS_M, (x, y))
            shape.collision_type, shape.friction = CONE, 0.8
            self.space.add(shape)
            self.cones.append(ConeBody(cone, x, y, shape))
        self._names.update({id(c.shape): c.cone.name for c in self.cones})
        self._terrain_polygons: list[tuple[list[tuple[float, float]], TerrainPatch]] = [
            ([(v.x_m, v.y_m) for v in patch.vertices], patch) for patch in course.terrain
        ]
        moment = pymunk.moment_for_box(body.mass_kg, (body.length_m, body.width_m))
        self.body = pymunk.Body(body.mass_kg, moment)
        self.body.position = (course.start.x_m, course.start.y_m)
        self.body.angle = course.start.yaw_rad
        self.hull = pymunk.Poly.create_box(self.body, (body.length_m, body.width_m), radius=0.01)
        self.hull.collision_type, self.hull.friction = ROBOT, 0.6
        half, side = body.length_m / 2, body.width_m / 2
        inner, outer = half - bumper.inset_m, half + bumper.reach_m
        self.bar = pymunk.Poly(self.body, [(inner, -side), (outer, -side), (outer, side), (inner, side)])
        self.bar.sensor = True
        # the contact bar is part of the rover: what it touches, the rover touched (a cone pressed by the bar
        # is touched even if the hull stops a few centimetres short of it)
        self.bar.collision_type = ROBOT
        self.space.add(self.body, self.hull, self.bar)
        # The wheels drive the body through a kinematic control body (pymunk's tank pattern): the
        # joints make the body follow the commanded velocity with at most the traction force, so
        # an obstacle stops the rover instead of being driven through.
        self.control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.control.position = self.body.position
        traction_n = TRACTION_G * body.mass_kg * 9.81
        self.pivot = pymunk.PivotJoint(self.control, self.body, (0, 0), (0, 0))
        self.pivot.max_bias, self.pivot.max_force = 0.0, traction_n
        self.gear = pymunk.GearJoint(self.control, self.body, 0.0, 1.0)
        self.gear.error_bias, self.gear.max_bias, self.gear.max_force = (
            0.0,
            0.0,
            traction_n * rover.drive.half_track_m * 4,
        )
        self.space.add(self.control, self.pivot, self.gear)
        self._robot_filter = pymunk.ShapeFilter(group=1)
        self.hull.filter = self.bar.filter = self._robot_filter
        self.space.on_collision(ROBOT, CONE, begin=self._on_cone, separate=self._on_separate)
        self.space.on_collision(ROBOT, OBSTACLE, begin=self._on_obstacle, separate=self._on_separate)
        self.space.on_collision(ROBOT, WALL, begin=self._on_obstacle, separate=self._on_separate)

    def _add_outline(self, outline: list[tuple[float, float]], kind: int, name: str) -> None:
        for a, b in zip(outline, outline[1:] + outline[:1], strict=True):
            segment = pymunk.Segment(self.space.static_body, a, b, 0.05)
            segment.collision_type, segment.friction = kind, 0.6
            self.space.add(segment)
            self._names[id(segment)] = name

    def _add_obstacle(self, item: CircleObstacle | PolygonObstacle) -> None:
        if isinstance(item, CircleObstacle):
            shape: pymunk.Shape = pymunk.Circle(
                self.space.static_body, item.radius_m, (item.centre.x_m, item.centre.y_m)
            )
            steps = 24
            outline = [
                (
                    item.centre.x_m + item.radius_m * math.cos(2 * math.pi * k / steps),
                    item.centre.y_m + item.radius_m * math.sin(2 * math.pi * k / steps),
                )
                for k in range(steps)
            ]
            shape.collision_type, shape.friction = OBSTACLE, 0.6
            self.space.add(shape)
            self._names[id(shape)] = item.name
        else:
            outline = [(v.x_m, v.y_m) for v in item.vertices]
            if cv2.isContourConvex(np.array(outline, dtype=np.float32).reshape(-1, 1, 2)):
                solid = pymunk.Poly(self.space.static_body, outline)
                solid.collision_type, solid.friction = OBSTACLE, 0.6
                self.space.add(solid)
                self._names[id(solid)] = item.name
            else:
                self._add_outline(outline, OBSTACLE, item.name)
        self.obstacles.append(Obstacle(item.name, outline, item.height_m, item.colour_rgb))

    def _other(self, arbiter: pymunk.Arbiter) -> str:
        return self._names.get(id(arbiter.shapes[1]), "map")

    def _on_cone(self, arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
        name = self._other(arbiter)
        self.contacts.cones.add(name)
        self.contacts.impact_speed_mps[name] = abs(self.body.velocity.length)
        self.touching.add(name)

    def _on_obstacle(self, arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
        name = self._other(arbiter)
        # scraping along an obstacle (contacts that break and re-form) is one collision
        if name not in self.touching and self.now_s - self._last_touch_s.get(name, -1e9) > COLLISION_DEBOUNCE_S:
            self.contacts.obstacles.add(name)
        self.touching.add(name)
        self._last_touch_s[name] = self.now_s

    def _on_separate(self, arbiter: pymunk.Arbiter, _space: pymunk.Space, _data: object) -> None:
        name = self._other(arbiter)
        self.touching.discard(name)
        self._last_touch_s[name] = self.now_s

    def reset(self) -> None:
        """The rover back on the course's start, at rest, touching nothing (a new run in the same world: the
        team carries the robot back to the start line)."""
        start = self.course.start
        for body in (self.body, self.control):
            body.position = (start.x_m, start.y_m)
            body.angle = start.yaw_rad
            body.velocity, body.angular_velocity = (0.0, 0.0), 0.0
        self.space.reindex_shapes_for_body(self.body)
        self.contacts, self.touching = Contacts(), set()
        self._last_touch_s.clear()

    # ------------------------------------------------------------------ queries

    def pose(self) -> tuple[float, float, float]:
        """True (x, y, yaw) of the rover's centre, ENU."""
        x, y = self.body.position
        return float(x), float(y), float(self.body.angle)

    def terrain_at(self, x: float, y: float) -> tuple[float, float]:
        """(friction, slip) of the ground under a point; the last matching patch wins."""
        friction, slip = 1.0, 0.0
        for polygon, patch in self._terrain_polygons:
            if _polygon_contains(polygon, x, y):
                friction, slip = patch.friction, patch.slip
        return friction, slip

    def ray(self, x: float, y: float, angle: float, max_range_m: float) -> float:
        """Distance along a ray to the first shape other than the rover, or ``max_range_m``."""
        end = (x + max_range_m * math.cos(angle), y + max_range_m * math.sin(angle))
        hit = self.space.segment_query_first((x, y), end, 0.0, self._robot_filter)
        return max_range_m if hit is None else float(hit.alpha * max_range_m)

    def nothing_within(self, x: float, y: float, reach_m: float) -> bool:
        """Whether no shape other than the rover's has its bounding box within ``reach_m`` of (x, y) on
        either axis: every ray from there shorter than that misses (a cheap test before casting them)."""
        box = pymunk.BB(x - reach_m, y - reach_m, x + reach_m, y + reach_m)
        return not self.space.bb_query(box, self._robot_filter)

    def bumper_pressed(self) -> bool:
        """Whether anything overlaps the front contact bar."""
        return any(
            info.shape is not None and info.shape.body is not self.body for info in self.space.shape_query(self.bar)
        )

    # ------------------------------------------------------------------ motion

    def step(self, v_mps: float, omega_rps: float, dt: float) -> Contacts:
        """Drive the rover at body speeds (v, omega) for ``dt`` s; what it touched."""
        if self.contacts.cones or self.contacts.obstacles:
            self.contacts = Contacts()  # the last step's, read by now; an empty one serves again
        self.now_s += dt
        angle = self.body.angle
        self.control.velocity = (v_mps * math.cos(angle), v_mps * math.sin(angle))
        self.control.angular_velocity = omega_rps
        self.space.step(dt)
        return self.contacts
