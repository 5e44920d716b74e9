"""Settings of the planner service (table ``[planner]``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from schemas.files import GeoPoint
from schemas.robot import Body
from services.common.geomap import GeoMap
from services.common.settings import CommonSettings, Section
from services.planner.costmap import Clearance, CostMap
from services.planner.planning import GRID, PLANNERS


class PlannerTable(Section):
    """Map, robot size, planner and the cone-order model."""

    course: Path | None = Field(default=None, description="Course file: its map, origin and cones.")
    map: Path | None = Field(default=None, description="Map georeference (overrides the course's).")
    mission: Path | None = Field(default=None, description="Mission file (cones), when there is no course.")
    origin: GeoPoint | None = Field(default=None, description="ENU origin, when there is no course.")
    margin_m: float = Field(
        default=0.55,
        ge=0.0,
        le=5.0,
        description="Hard clearance beyond the footprint for the OMPL planners, which have no soft cost, m.",
    )
    clearance_weight: float = Field(
        default=1.0, ge=0.0, le=100.0, description="Extra cost per metre at the footprint's edge (1: twice the price)."
    )
    clearance_scaling_per_m: float = Field(
        default=3.0, gt=0.0, le=50.0, description="Decay of the clearance cost with distance, 1/m."
    )
    clearance_reach_m: float = Field(
        default=1.5, ge=0.0, le=20.0, description="The clearance cost ends this far beyond footprint and berth, m."
    )
    berth_per_sigma: float = Field(
        default=1.0,
        ge=0.0,
        le=5.0,
        description="Berth: the full clearance cost reaches this many pose standard deviations beyond the footprint.",
    )
    max_berth_m: float = Field(default=1.0, ge=0.0, le=5.0, description="The berth's cap, m.")
    costmap_period_s: float = Field(
        default=1.0, gt=0.0, le=60.0, description="How often the cost map is looked at for a change to publish, s."
    )
    costmap_repeat_s: float = Field(
        default=10.0, gt=0.0, le=3600.0, description="The cost map is published again after this long unchanged, s."
    )
    obstacle_lifetime_s: float = Field(
        default=30.0, gt=0.0, le=3600.0, description="A sonar mark not seen again for this long is forgotten, s."
    )
    obstacle_recent_s: float = Field(
        default=5.0,
        gt=0.0,
        le=3600.0,
        description="Marks seen this recently may close a passage the map has open; older ones may not, s.",
    )
    start_tolerance_m: float = Field(
        default=3.0, ge=0.0, le=20.0, description="The robot's pose may move this far out of an obstacle to plan."
    )
    planner: str = Field(
        default=GRID, pattern="^(" + "|".join(PLANNERS) + ")$", description="astar (grid) or an OMPL planner."
    )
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


def costmap_for(table: PlannerTable, body: Body, geomap: GeoMap) -> CostMap:
    """The cost map the table's planner plans on: the body's footprint hard and the clearance soft for ``astar``;
    footprint plus ``margin_m`` hard for the OMPL planners (the paper's configuration space)."""
    footprint = body.footprint_radius_m
    if table.planner == GRID:
        clearance = Clearance(table.clearance_weight, table.clearance_scaling_per_m, table.clearance_reach_m)
        return CostMap(geomap, footprint, clearance, lifetime_s=table.obstacle_lifetime_s)
    return CostMap(geomap, footprint + table.margin_m, lifetime_s=table.obstacle_lifetime_s)


class PlannerSettings(CommonSettings):
    """Settings of ``magellan run planner``."""

    planner: PlannerTable = Field(default_factory=PlannerTable)
