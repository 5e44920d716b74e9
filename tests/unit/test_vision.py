"""Vision: every step of the pipeline, the tracker's gating and reset on a frame sequence, calibration."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.common.geomap import load_course
from services.simulator.camera import Camera as Renderer
from services.simulator.settings import COURSES, RobotParams
from services.simulator.world import World
from services.vision.calibrate import fit, read, write
from services.vision.dataset import generate
from services.vision.detector import (
    Camera,
    Detection,
    Detector,
    Segment,
    channel_similarity,
    color_similarity,
    lookup_tables,
)
from services.vision.settings import Bounds, Similarity, VisionTable
from services.vision.tracker import Tracker, predict_state

TABLE = VisionTable()
CAMERA = Camera(640, 480, 520.0, 520.0, 320.0, 240.0)


def test_algorithm_1_channel_and_colour_similarity() -> None:
    b = Bounds(min=10, min_optimal=20, max_optimal=30, max=50)
    assert [channel_similarity(v, b) for v in (5, 10, 15, 20, 25, 30, 40, 50, 60)] == pytest.approx(
        [0.0, 0.0, 0.5, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0]
    )
    s = Similarity(L=b, a=b, b=Bounds(min=0, min_optimal=100, max_optimal=150, max=200))
    assert color_similarity(15, 25, 50, s) == pytest.approx(0.5 * 1.0 * 0.5)


def test_the_lookup_tables_equal_algorithm_1() -> None:
    luts = lookup_tables(TABLE.similarity)
    detector = Detector(TABLE)
    rng = np.random.default_rng(0)
    lab = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    got = detector.similarity(lab)
    for y, x in [(0, 0), (5, 7), (19, 29), (10, 3)]:
        L, a, b = (int(v) for v in lab[y, x])
        assert got[y, x] == pytest.approx(color_similarity(L, a, b, TABLE.similarity), abs=1e-6)
    assert all(len(t) == 256 for t in luts)


def test_preprocessing_removes_a_bright_speck() -> None:
    image = np.full((40, 40, 3), (30, 100, 230), np.uint8)  # orange (BGR)
    image[20, 20] = (255, 255, 255)
    out = Detector(TABLE).preprocess(image)
    assert tuple(out[20, 20]) == (30, 100, 230)


def orange_scene() -> np.ndarray:
    image = np.full((120, 160, 3), (60, 110, 70), np.uint8)  # grass
    cv2.fillConvexPoly(image, np.array([(60, 100), (90, 100), (78, 40), (72, 40)]), (16, 96, 255))  # a cone
    cv2.rectangle(image, (110, 60), (140, 100), (16, 96, 255), -1)  # an orange box
    return image


def test_seeds_grow_into_regions_bounded_by_colour_and_similarity() -> None:
    detector = Detector(TABLE)
    lab = np.asarray(cv2.cvtColor(orange_scene(), cv2.COLOR_BGR2LAB), np.uint8)
    segments = detector.segments(lab.copy(), detector.similarity(lab))
    boxes = sorted(s.box() for s in segments)
    assert len(boxes) == 2
    cone, box = boxes
    assert cone[0] == 60 and cone[2] == 31 and cone[3] == 61
    assert box == (110, 60, 31, 41)
    # a region does not grow across a colour edge larger than t_e, even between two similar colours
    two_tone = np.full((40, 80, 3), (16, 96, 255), np.uint8)
    two_tone[:, 40:] = (40, 110, 250)
    lab2 = np.asarray(cv2.cvtColor(two_tone, cv2.COLOR_BGR2LAB), np.uint8)
    assert len(detector.segments(lab2.copy(), detector.similarity(lab2))) == 2


def test_a_cone_split_by_its_band_is_merged_and_the_shape_check_tells_it_from_a_box() -> None:
    detector = Detector(TABLE)
    body = np.zeros((100, 100), np.uint8)
    cv2.fillConvexPoly(body, np.array([(30, 90), (70, 90), (60, 50), (40, 50)]), 255)
    top = np.zeros((100, 100), np.uint8)
    cv2.fillConvexPoly(top, np.array([(43, 40), (57, 40), (52, 10), (48, 10)]), 255)
    segments = [Segment(*np.nonzero(body)), Segment(*np.nonzero(top))]
    merged = detector.merge(segments)
    assert len(merged) == 1 and merged[0][1] is True
    accepted, angle, ratio = detector.shape(merged[0][0], True)
    assert accepted and 15 < angle < 40 and 1.5 < ratio < 2.5
    box = np.zeros((100, 100), np.uint8)
    box[20:90, 30:70] = 255
    accepted, angle, _ = detector.shape(Segment(*np.nonzero(box)), True)
    assert not accepted and abs(angle) < 2, "parallel edges: not a cone"


def test_eq26_distance_and_the_bearing_from_the_column() -> None:
    raw = Detector(VisionTable(distance_coefficients=(0.0, 1.0, 0.0)))
    # a 47.5-pixel cone: its field of view is 47.5 * (2 atan(240 / 520) / 480) rad
    fov = 47.5 * 2 * math.atan(240 / 520) / 480
    prior, corrected = raw.distance(47.5, CAMERA)
    assert prior == pytest.approx(0.457 / math.tan(fov)) and corrected == prior
    quadratic = Detector(VisionTable(distance_coefficients=(0.5, 0.9, 0.01)))
    assert quadratic.distance(47.5, CAMERA)[1] == pytest.approx(0.5 + 0.9 * prior + 0.01 * prior**2)
    d = Detection((100, 200, 20, 40), 500, 28.0, 1.6, 5.0, 5.0, math.atan((320 - 110) / 520))
    assert math.degrees(d.bearing_rad) == pytest.approx(22.0, abs=0.1)
    assert d.left_m == pytest.approx(5.0 * (320 - 110) / 520)


def test_detection_on_rendered_frames_finds_cones_and_their_distance() -> None:
    samples, camera = generate(36, seed=21)
    detector = Detector(TABLE)
    hits = cones = false = 0
    errors = []
    for sample in samples:
        found = detector.detect(sample.image, camera)
        for truth in (c for c in sample.cones if c.distance_m <= 15):
            cones += 1
            match = [d for d in found if abs(d.bearing_rad - truth.bearing_rad) < math.radians(3)]
            if match:
                hits += 1
                errors.append(abs(match[0].distance_m - truth.distance_m) / truth.distance_m)
        false += any(all(abs(d.bearing_rad - c.bearing_rad) >= math.radians(3) for c in sample.cones) for d in found)
    print(f"recall {hits}/{cones}, false frames {false}/{len(samples)}, mean distance error {np.mean(errors):.3f}")
    assert hits >= 0.9 * cones and false <= 2 and float(np.mean(errors)) < 0.08


def test_eq27_prediction_keeps_a_fixed_cone_fixed_in_the_world() -> None:
    # robot at the origin facing east, cone 5 m ahead of the camera (C = 0.35 m) and 1 m left
    C, v, w, T = 0.35, 0.5, 0.2, 0.05
    s = np.array([5.0, 0.0, 1.0, 0.0])
    s, _ = predict_state(s, T, v, w, C)  # the first step sets the rates from the odometry
    x, y, yaw = 0.0, 0.0, 0.0
    for _ in range(20):
        s, F = predict_state(s, T, v, w, C)
        x, y, yaw = x + v * math.cos(yaw) * T, y + v * math.sin(yaw) * T, yaw + w * T
    # where the cone really is relative to the camera after 1 s
    cam = (x + C * math.cos(yaw), y + C * math.sin(yaw))
    dx, dy = 5.35 - cam[0], 1.0 - cam[1]
    truth = (dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw))
    assert (s[0], s[2]) == pytest.approx(truth, abs=0.05)
    assert F[0, 1] == T and F[2, 3] == T


def detection_at(forward: float, left: float) -> Detection:
    return Detection((300, 240, 20, 40), 400, 28.0, 1.6, forward, forward, math.atan2(left, forward))


def test_the_tracker_gates_outliers_and_is_reset_after_five_rejections() -> None:
    tracker = Tracker(TABLE.tracking, TABLE.shape)
    t = 0.0
    state = tracker.update(detection_at(8.0, 0.5), t)
    assert state.tracking and state.updated
    for _ in range(5):  # a steady cone, approached at 0.5 m/s
        t += 0.1
        tracker.predict(0.1, 0.5, 0.0)
        state = tracker.update(detection_at(8.0 - 5 * t * 0.1 * 2, 0.5), t)
    assert state.updated and state.rejections == 0
    tracker.predict(0.1, 0.5, 0.0)
    state = tracker.update(detection_at(3.0, -2.0), t + 0.1)  # an orange bin somewhere else
    assert not state.updated and state.rejections == 1 and state.tracking
    for k in range(4):
        tracker.predict(0.1, 0.5, 0.0)
        state = tracker.update(detection_at(3.0, -2.0), t + 0.2 + 0.1 * k)
    assert not state.tracking, "five rejections in a row abandon the track"
    assert tracker.abandoned == 1 and tracker.roi(CAMERA) is None, "the next frame is searched in full"
    state = tracker.update(detection_at(3.0, -2.0), t + 1.0)
    assert state.tracking and state.x_m == pytest.approx(3.0), "a new track starts from the next detection"


def test_the_region_of_interest_contains_the_predicted_cone() -> None:
    tracker = Tracker(TABLE.tracking, TABLE.shape)
    tracker.update(detection_at(4.0, 0.6), 0.0)
    roi = tracker.roi(CAMERA)
    assert roi is not None
    x0, y0, w, h = roi
    column = 320 - 520 * 0.6 / 4.0
    base_row = 240 + 520 * 0.45 / 4.0
    assert x0 < column < x0 + w and y0 < 240 and base_row < y0 + h


def test_calibration_fits_and_round_trips(tmp_path) -> None:
    rng = np.random.default_rng(2)
    pairs = []
    for _ in range(40):
        true = float(rng.uniform(1, 15))
        pairs.append((true * 1.1 + 0.02 * true**2, true, True))
        pairs.append((true * 1.3, true, False))
    found = fit(pairs)
    c0, c1, c2 = found.body_coefficients
    assert c1 == pytest.approx(1 / 1.3, abs=1e-6) and abs(c0) < 1e-6 and abs(c2) < 1e-6
    path = tmp_path / "calibration.toml"
    write(path, found)
    whole, body = read(path)
    assert body == pytest.approx(found.body_coefficients, abs=1e-5)
    assert whole == pytest.approx(found.coefficients, abs=1e-5)


def test_the_tracker_on_a_rendered_frame_sequence_follows_the_cone_then_resets_when_it_is_gone() -> None:
    course, geomap = load_course(COURSES / "open_field.toml")
    robot = RobotParams()
    world = World(course, geomap, robot)
    renderer = Renderer(world, width_px=640, height_px=480, fx_px=robot.camera_fx_px,
                        mount_height_m=robot.camera_height_m, lighting="day", noise_sigma=3.0, jpeg_quality=80,
                        rng=np.random.default_rng(4))  # fmt: skip
    camera = Camera(640, 480, renderer.fx, renderer.fy, renderer.cx, renderer.cy)
    detector, tracker = Detector(TABLE), Tracker(TABLE.tracking, TABLE.shape)
    cone = (15.0, 25.0)
    yaw = math.atan2(25.0 - 18.0, 15.0 - 9.0)
    t, states, errors = 0.0, [], []

    def frame(x: float, y: float, heading: float) -> np.ndarray:
        jpeg = renderer.encode(renderer.render((x, y, heading)))
        return np.asarray(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), np.uint8)

    # approaching at 1 m/s, 10 frames a second: the track follows, inside its region of interest
    for k in range(30):
        x, y = 9.0 + 0.1 * k * math.cos(yaw), 18.0 + 0.1 * k * math.sin(yaw)
        tracker.predict(0.1, 1.0, 0.0)
        roi = tracker.roi(camera) if tracker.tracking else None
        found = detector.detect(frame(x, y, yaw), camera, roi)
        states.append(tracker.update(found[0] if found else None, t))
        t += 0.1
        true = math.dist((x + 0.35 * math.cos(yaw), y + 0.35 * math.sin(yaw)), cone)
        errors.append(abs(states[-1].distance_m - true) / true)
        assert states[-1].tracking and errors[-1] < 0.15
    assert sum(s.updated for s in states) >= 27 and float(np.mean(errors)) < 0.10
    # the rover turns away: five frames without the cone abandon the track, and the full frame is searched
    for _ in range(5):
        tracker.predict(0.1, 0.0, 0.0)
        away = detector.detect(frame(x, y, yaw + math.pi), camera)
        state = tracker.update(away[0] if away else None, t)
    assert not state.tracking and tracker.abandoned == 1 and tracker.roi(camera) is None
    found = detector.detect(frame(x, y, yaw), camera)
    assert tracker.update(found[0], t).tracking, "facing it again, a new track starts from the full frame"
