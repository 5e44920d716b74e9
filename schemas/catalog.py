"""The actions and conditions each module declares (paper Section 4: the library of the FSM file).

This is the contract between the organizational and functional levels:
``magellan fsm check`` validates a description file against it off-line,
services declare their actions and conditions from it (so the running
registry and the catalog cannot drift), and the orchestrator checks the
live registries against the file at start.

A condition with parameters carries a threshold rule per parameter: the
module publishes its measurement in ``ConditionEvent.values`` and the
orchestrator compares it with the file's argument (``near_target(distance_m:
5)`` holds while ``values["distance_m"] <= 5``). A condition without
parameters holds while the module says it is ``active``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class Params(BaseModel):
    """Base of every action's and condition's parameter model: unknown arguments are refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class NoParams(Params):
    """No parameters."""


Op = Literal["<=", ">=", "<", ">", "=="]


@dataclass(frozen=True)
class Threshold:
    """How a condition's parameter is compared with the module's measurement of the same name."""

    value: str
    op: Op


@dataclass(frozen=True)
class ActionSpec:
    """An action a module serves."""

    service: str
    name: str
    params: type[Params]
    description: str


@dataclass(frozen=True)
class ConditionSpec:
    """A condition a module raises."""

    service: str
    name: str
    params: type[Params]
    description: str
    thresholds: dict[str, Threshold] = field(default_factory=dict)


# ---------------------------------------------------------------------------- parameter models


class SetOrigin(Params):
    """Where the course ENU origin goes; without coordinates, at the current GPS fix."""

    latitude_deg: float | None = Field(default=None, ge=-90, le=90)
    longitude_deg: float | None = Field(default=None, ge=-180, le=180)


class SelectFilter(Params):
    """Which fusion filter runs."""

    filter: Literal["ekf", "ukf"]


class Speed(Params):
    """A cruise speed."""

    speed_mps: float | None = Field(default=None, gt=0.0, le=3.0, description="m/s; default from settings")


class BackUp(Params):
    """Drive backwards a distance."""

    distance_m: float = Field(default=1.0, gt=0.0, le=10.0)
    speed_mps: float = Field(default=0.3, gt=0.0, le=1.0)


class SetSpeed(Params):
    """Set the cruise speed."""

    speed_mps: float = Field(gt=0.0, le=3.0)


class Search(Params):
    """Which cone vision should look for; the planner's current cone by default."""

    cone: str | None = Field(default=None, max_length=64)


class SetMap(Params):
    """A map georeference file to load."""

    path: str = Field(min_length=1, max_length=512)


class PlanRoute(Params):
    """Plan to a named cone, to a point, or (neither given) to the next cone of the cone order."""

    cone: str | None = Field(default=None, max_length=64)
    x_m: float | None = None
    y_m: float | None = None


class AddObstacle(Params):
    """An obstacle met on the way, ENU."""

    x_m: float
    y_m: float
    radius_m: float = Field(default=0.5, gt=0.0, le=20.0)


class Distance(Params):
    """A distance threshold."""

    distance_m: float = Field(gt=0.0, le=1000.0)


class Strayed(Params):
    """How far from the route counts as strayed (the paper: 10 m)."""

    distance_m: float = Field(default=10.0, gt=0.0, le=1000.0)


class NearTarget(Params):
    """How near the target counts as near (the paper: 5 m)."""

    distance_m: float = Field(default=5.0, gt=0.0, le=100.0)


class Press(Params):
    """A button of the robot."""

    button: Literal["start", "stop"]


ACTIONS: tuple[ActionSpec, ...] = (
    ActionSpec("localization", "set_origin", SetOrigin, "Define the coordinate system origin (inside the map)."),
    ActionSpec("localization", "reset", NoParams, "Restart the filter from the next GPS fix."),
    ActionSpec("localization", "select_filter", SelectFilter, "Run the EKF or the UKF."),
    ActionSpec("motion", "follow_route", Speed, "Track the current route with the virtual robot (Eqs. 7-11)."),
    ActionSpec("motion", "stop", NoParams, "Stop the wheels."),
    ActionSpec("motion", "approach_target", Speed, "Drive to the tracked cone (Eq. 13)."),
    ActionSpec("motion", "back_up", BackUp, "Back away, after touching a cone."),
    ActionSpec("motion", "set_speed", SetSpeed, "Set the cruise speed."),
    ActionSpec("vision", "search", Search, "Look for a cone and track it (Eq. 27)."),
    ActionSpec("vision", "stop", NoParams, "Stop detecting."),
    ActionSpec("planner", "set_map", SetMap, "Load a geo-referenced map."),
    ActionSpec("planner", "plan_route", PlanRoute, "Plan a route (grid A* or OMPL) to a cone or a point."),
    ActionSpec("planner", "replan", NoParams, "Plan again to the current goal with the obstacles met."),
    ActionSpec("planner", "add_obstacle", AddObstacle, "Add an obstacle met on the way to the local layer."),
    ActionSpec("planner", "next_cone", NoParams, "Mark the current cone done and move to the next of the order."),
    ActionSpec("planner", "clear_obstacles", NoParams, "Forget the local obstacle layer (a recovery)."),
    ActionSpec("planner", "skip_cone", NoParams, "Give up the current bonus cone (never the destination)."),
    ActionSpec("simulator", "press", Press, "Press the start or stop button for 0.5 s."),
    ActionSpec("simulator", "pause", NoParams, "Freeze simulated time."),
    ActionSpec("simulator", "resume", NoParams, "Let simulated time run again."),
    ActionSpec("simulator", "status", NoParams, "Simulated time and the referee's view of the run."),
)

CONDITIONS: tuple[ConditionSpec, ...] = (
    ConditionSpec("localization", "pose_valid", NoParams, "The pose estimate is usable."),
    ConditionSpec("localization", "gps_lost", NoParams, "No accepted GPS fix for a while."),
    ConditionSpec("localization", "gps_ok", NoParams, "GPS fixes are being accepted."),
    ConditionSpec("localization", "origin_set", NoParams, "The coordinate system origin is defined."),
    ConditionSpec("motion", "segment_done", NoParams, "The virtual robot finished a segment."),
    ConditionSpec("motion", "route_done", NoParams, "The route's last segment is done."),
    ConditionSpec(
        "motion",
        "strayed_from_route",
        Strayed,
        "The robot is far from the route.",
        {"distance_m": Threshold("distance_m", ">=")},
    ),
    ConditionSpec(
        "motion", "near_target", NearTarget, "The target cone is near.", {"distance_m": Threshold("distance_m", "<=")}
    ),
    ConditionSpec("motion", "contact", NoParams, "The front contact bar is pressed (debounced)."),
    ConditionSpec("motion", "stalled", NoParams, "No progress while commanding motion."),
    ConditionSpec("motion", "obstacle_detected", NoParams, "The DVZ is deformed by an obstacle."),
    ConditionSpec("motion", "obstacle_cleared", NoParams, "The DVZ is clear again."),
    ConditionSpec("motion", "backed_up", NoParams, "A back_up action has finished."),
    ConditionSpec("vision", "target_visible", NoParams, "The cone is tracked."),
    ConditionSpec("vision", "target_lost", NoParams, "The track was abandoned."),
    ConditionSpec("vision", "contact_confirmed", NoParams, "The bumper fired where the tracked cone is."),
    ConditionSpec("planner", "route_ready", NoParams, "A route has been planned and published."),
    ConditionSpec("planner", "no_route", NoParams, "Planning failed (the reply says why)."),
    ConditionSpec("planner", "mission_complete", NoParams, "The destination cone is done."),
)


def action(service: str, name: str) -> ActionSpec:
    """The catalog entry of ``service``'s action ``name``."""
    for spec in ACTIONS:
        if (spec.service, spec.name) == (service, name):
            return spec
    raise KeyError(f"{service} declares no action {name!r}")


def condition(service: str, name: str) -> ConditionSpec:
    """The catalog entry of ``service``'s condition ``name``."""
    for spec in CONDITIONS:
        if (spec.service, spec.name) == (service, name):
            return spec
    raise KeyError(f"{service} declares no condition {name!r}")
