"""The planner service over Zenoh: plan_route from the published pose, typed failures, add_obstacle replans, the
sonar's obstacle layer, clear_obstacles and skip_cone."""

from __future__ import annotations

import threading
import time

import pytest

from schemas import keys
from schemas.base import Header, Quaternion, Vector3
from schemas.messages import ConditionEvent, PoseWithCovariance, Route, SonarScan
from services.common.codec import decode, encode
from services.common.errors import ActionFailed
from services.simulator.settings import COURSES
from tests.integration.harness import Hub, wait_for

ROBOGAMES = COURSES / "robogames.toml"


def publish_pose(hub: Hub, stop: threading.Event, x: float, y: float) -> None:
    key = keys.POSE.key(robot=hub.robot)
    identity = [1.0 if i % 7 == 0 else 0.0 for i in range(36)]
    while not stop.is_set():
        pose = PoseWithCovariance(
            header=Header(stamp_ns=time.time_ns()), position_m=Vector3(x=x, y=y, z=0.0),
            orientation=Quaternion(w=1.0, x=0.0, y=0.0, z=0.0), velocity_mps=Vector3(x=0.0, y=0.0, z=0.0),
            pose_covariance=identity, velocity_covariance_m2ps2=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        )  # fmt: skip
        hub.session.put(key, encode(pose))
        time.sleep(0.05)


def test_the_planner_answers_plan_route_over_zenoh(hub: Hub) -> None:
    with hub.collect(keys.ROUTE.key(robot=hub.robot)) as routes, \
            hub.collect(keys.CONDITION.pattern(robot=hub.robot)) as conditions:  # fmt: skip
        hub.start("services.planner", "--course", str(ROBOGAMES), "--set", "planner.seed=7", name="planner")
        hub.wait_alive("planner")
        with pytest.raises(ActionFailed) as no_pose:
            hub.client.call("planner", "plan_route", {}, timeout_s=10)
        assert no_pose.value.reply.code == "no_pose"
        stop = threading.Event()
        sender = threading.Thread(target=publish_pose, args=(hub, stop, 0.0, 0.0), daemon=True)
        sender.start()
        try:
            time.sleep(0.5)
            reply = hub.client.call("planner", "plan_route", {"cone": "cone_nw"}, timeout_s=10)
            assert reply.result["goal"] == "cone_nw" and reply.result["length_m"] > 60
            wait_for(lambda: routes, timeout_s=5, what="a route")
            route = decode(routes[-1][1], Route)
            assert route.goal_id == "cone_nw" and route.planner == "astar"
            assert (route.segments[0].start.x_m, route.segments[0].start.y_m) == pytest.approx((0.0, 0.0), abs=0.3)
            assert (route.segments[-1].end.x_m, route.segments[-1].end.y_m) == pytest.approx((-45.0, 52.0), abs=0.3)
            # the next cone of the order (the planner chooses), then a typed failure in the reply
            reply = hub.client.call("planner", "plan_route", {}, timeout_s=20)
            assert reply.result["goal"] in {"cone_nw", "cone_ne"}, "the order visits the bonus cones first"
            with pytest.raises(ActionFailed) as failure:
                hub.client.call("planner", "plan_route", {"x_m": 200.0, "y_m": 0.0}, timeout_s=10)
            assert failure.value.reply.code == "goal_in_obstacle"
            # an obstacle on the route: added to the local layer, the goal replanned around it
            before = len(routes)
            hub.client.call("planner", "plan_route", {"cone": "finish"}, timeout_s=10)
            # the reply can come before the route it published reaches this subscriber (a loaded host)
            wait_for(
                lambda: len(routes) > before and decode(routes[-1][1], Route).goal_id == "finish",
                timeout_s=5,
                what="the route to the finish",
            )
            first = decode(routes[-1][1], Route)
            seg = first.segments[0]
            mid = ((seg.start.x_m + seg.end.x_m) / 2, (seg.start.y_m + seg.end.y_m) / 2)
            count = len(routes)
            reply = hub.client.call("planner", "add_obstacle", {"x_m": mid[0], "y_m": mid[1], "radius_m": 1.5},
                                    timeout_s=20)  # fmt: skip
            assert reply.result["replanned"] is True
            wait_for(lambda: len(routes) > count, timeout_s=5, what="the replanned route")
            second = decode(routes[-1][1], Route)
            assert second.segments != first.segments
        finally:
            stop.set()
            sender.join(timeout=2)
    events = [decode(payload, ConditionEvent) for _key, payload in conditions]
    assert any(e.condition == "route_ready" and e.active for e in events)
    assert any(e.condition == "no_route" and e.active and "goal_in_obstacle" in e.detail for e in events)


def test_the_sonar_marks_the_layer_and_recoveries_clear_it_and_skip_bonus_cones(hub: Hub) -> None:
    hub.start("services.planner", "--course", str(ROBOGAMES), "--set", "planner.seed=7", name="planner")
    hub.wait_alive("planner")
    stop = threading.Event()
    sender = threading.Thread(target=publish_pose, args=(hub, stop, 0.0, 0.0), daemon=True)
    sender.start()
    try:
        time.sleep(0.5)
        # something 2 m ahead (east) of the robot, seen by the front rangers
        scan = SonarScan(header=Header(stamp_ns=time.time_ns()), ranges_m=[6.0, 2.0, 2.0, 6.0],
                         angles_rad=[-0.7, -0.1, 0.1, 0.7], max_range_m=6.0)  # fmt: skip
        for _ in range(5):
            hub.session.put(keys.SONAR.key(robot=hub.robot), encode(scan))
            time.sleep(0.1)
        reply = hub.client.call("planner", "clear_obstacles", {}, timeout_s=10)
        assert reply.result["cleared_marks"] >= 1, "the returns were marked, then cleared"
        assert hub.client.call("planner", "clear_obstacles", {}, timeout_s=10).result["cleared_marks"] == 0
        # the order starts with a bonus cone: skipped, the next is planned; the destination is never skipped
        first = hub.client.call("planner", "plan_route", {}, timeout_s=20).result["goal"]
        skipped = hub.client.call("planner", "skip_cone", {}, timeout_s=10).result
        assert skipped["skipped"] == first and skipped["next"] != first
        while (current := hub.client.call("planner", "plan_route", {}, timeout_s=20).result["goal"]) != "finish":
            hub.client.call("planner", "skip_cone", {}, timeout_s=10)
        assert current == "finish"
        with pytest.raises(ActionFailed) as refused:
            hub.client.call("planner", "skip_cone", {}, timeout_s=10)
        assert refused.value.reply.code == "destination"
    finally:
        stop.set()
        sender.join(timeout=2)
