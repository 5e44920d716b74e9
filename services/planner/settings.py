"""Settings of the planner service (table ``[planner]``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from schemas.files import GeoPoint
from services.common.settings import CommonSettings, Section
from services.planner.planning import PLANNERS


class PlannerTable(Section):
    """Map, robot size, planner and the cone-order model."""

    course: Path | None = Field(default=None, description="Course file: its map, origin and cones.")
    map: Path | None = Field(default=None, description="Map georeference (overrides the course's).")
    mission: Path | None = Field(default=None, description="Mission file (cones), when there is no course.")
    origin: GeoPoint | None = Field(default=None, description="ENU origin, when there is no course.")
    robot_radius_m: float = Field(default=0.45, gt=0.0, le=5.0, description="Half the rover's diagonal, m.")
    margin_m: float = Field(
        default=0.55, ge=0.0, le=5.0, description="Clearance beyond the robot's radius (localization error), m."
    )
    start_tolerance_m: float = Field(
        default=3.0, ge=0.0, le=20.0, description="The robot's pose may move this far out of an obstacle to plan."
    )
    planner: str = Field(default="rrt", pattern="^(" + "|".join(PLANNERS) + ")$", description="OMPL planner.")
    time_limit_s: float = Field(
        default=2.5,
        gt=0.0,
        le=60.0,
        description="Wall-clock safety limit of one plan (the budget is iterations), s; under the orchestrator's 3 s.",
    )
    iterations: int = Field(
        default=20_000, ge=100, le=10_000_000, description="Samples one attempt may draw: a deterministic budget."
    )
    attempts: int = Field(default=6, ge=1, le=50, description="Planner runs per plan; the shortest is kept.")
    cruise_mps: float = Field(default=1.0, gt=0.0, le=5.0, description="Speed for the cone order's time model.")
    approach_s: float = Field(default=20.0, ge=0.0, le=600.0, description="Time per cone: approach, touch, back off.")
    obstacle_radius_m: float = Field(default=0.6, gt=0.0, le=20.0, description="Default size of a reported obstacle.")
    replan_on_obstacle: bool = Field(default=True, description="Replan at once when an obstacle is added.")
    seed: int | None = Field(default=None, description="OMPL seed (once per process), for reproducible plans.")


class PlannerSettings(CommonSettings):
    """Settings of ``magellan run planner``."""

    planner: PlannerTable = Field(default_factory=PlannerTable)
