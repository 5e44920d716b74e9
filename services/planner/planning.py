"""Route planning on the configuration space with OMPL (paper Section 5.5): RRT by default.

One call plans one leg, start to goal, in the ENU plane:

1. Start and goal are checked: inside an obstacle itself (or off the map) is
   a typed failure; inside only the inflation (the robot beside a wall, a
   cone against it) they move to the nearest free point within the
   inflation radius, since the robot is physically there. A start given
   with ``start_tolerance_m`` (the robot's pose, as uncertain as the
   localization) may also move out of an obstacle by that much more.
2. If start and goal lie in different connected components of the free
   space, no planner can succeed: ``no_path`` at once, without spending the
   time limit.
3. A straight line that is free is the route (the optimum, no sampling).
4. Otherwise the named OMPL planner (``rrt``, ``rrtconnect``, ``rrtstar``,
   ``informed_rrtstar``) runs with a Python validity checker on the
   configuration space, ``attempts`` times, each within ``iterations``
   samples (a deterministic budget: with a seed, the same map and ends give
   the same route on any machine) and the wall-clock time limit (a safety
   net that should never be what stops it; a single
   RRT run often goes round an obstacle the long way: the shortest of a few
   is kept), each simplified by OMPL's path simplifier (vertex reduction and
   partial shortcuts) and string-pulled; then a final pass of ours on the
   grid: line-of-sight string pulling, and each waypoint slid
   toward the chord of its neighbours while the free space allows, which
   pulls the route taut around the obstacles' corners (OMPL's shortcutting
   is random and stops short of that). No exact solution within the time
   limit is ``timeout``.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from services.common.errors import ActionError
from services.planner.costmap import CostMap

ou.setLogLevel(ou.LOG_WARN)

PLANNERS = {
    "rrt": og.RRT,
    "rrtconnect": og.RRTConnect,
    "rrtstar": og.RRTstar,
    "informed_rrtstar": og.InformedRRTstar,
}
Point = tuple[float, float]
GOAL_BIAS = 0.2
"""Of RRT's samples, the share drawn at the goal (OMPL's default 0.05; more gives straighter first paths)."""


class PlanFailure(ActionError):
    """A planning failure; ``code`` says which."""

    code = "no_path"


class StartInObstacle(PlanFailure):
    code = "start_in_obstacle"


class GoalInObstacle(PlanFailure):
    code = "goal_in_obstacle"


class NoPath(PlanFailure):
    code = "no_path"


class Timeout(PlanFailure):
    code = "timeout"


@dataclass
class Plan:
    """A planned leg."""

    waypoints: list[Point]
    planner: str
    solve_s: float
    simplify_s: float
    raw_length_m: float
    tree: list[tuple[Point, Point]] = field(default_factory=list)

    @property
    def length_m(self) -> float:
        return path_length(self.waypoints)


DEFAULT_ITERATIONS = 20_000
"""Samples one attempt may draw before it gives up (the planner's deterministic budget)."""


def path_length(points: list[Point]) -> float:
    """Sum of the segment lengths."""
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points))


def _endpoint(costmap: CostMap, point: Point, failure: type[PlanFailure], what: str, tolerance_m: float = 0.0) -> Point:
    if costmap.is_free(*point):
        return point
    if costmap.in_obstacle(*point) and tolerance_m <= 0.0:
        raise failure(f"the {what} ({point[0]:.1f}, {point[1]:.1f}) m is inside an obstacle or off the map")
    moved = costmap.nearest_free(*point, within_m=costmap.inflation_m + 2 * costmap.mpp + tolerance_m)
    if moved is None:
        raise failure(f"the {what} ({point[0]:.1f}, {point[1]:.1f}) m has no free space within the robot's radius")
    return moved


def _same_component(costmap: CostMap, a: Point, b: Point) -> bool:
    labels = costmap.components()
    pa, pb = costmap.pixel(*a), costmap.pixel(*b)
    return pa is not None and pb is not None and labels[pa] != 0 and labels[pa] == labels[pb]


def string_pull(costmap: CostMap, points: list[Point]) -> list[Point]:
    """Keep only the waypoints needed: from each kept point, jump to the farthest one in line of sight."""
    if len(points) <= 2:
        return list(points)
    out = [points[0]]
    i = 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1 and not costmap.segment_free(points[i], points[j]):
            j -= 1
        out.append(points[j])
        i = j
    return out


def _closest_on_segment(p: Point, a: Point, c: Point) -> Point:
    dx, dy = c[0] - a[0], c[1] - a[1]
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / length2))
    return a[0] + t * dx, a[1] + t * dy


def tighten(costmap: CostMap, points: list[Point], *, rounds: int = 25, bisections: int = 6) -> list[Point]:
    """Pull the route taut within its homotopy class: each interior waypoint slides toward the chord of its
    neighbours as far as the free space allows (bisection), then unneeded waypoints go (string pulling);
    repeated until nothing moves by more than half a pixel."""
    points = string_pull(costmap, points)
    tolerance = 0.5 * costmap.mpp
    free = costmap.segment_free
    for _ in range(rounds):
        moved = False
        for i in range(1, len(points) - 1):
            a, p, c = points[i - 1], points[i], points[i + 1]
            target = _closest_on_segment(p, a, c)
            if math.hypot(target[0] - p[0], target[1] - p[1]) < tolerance:
                continue
            lo, hi = 0.0, 1.0
            for _ in range(bisections):
                mid = 0.5 * (lo + hi)
                q = (p[0] + mid * (target[0] - p[0]), p[1] + mid * (target[1] - p[1]))
                if free(a, q) and free(q, c):
                    lo = mid
                else:
                    hi = mid
            step = lo * math.hypot(target[0] - p[0], target[1] - p[1])
            if step >= tolerance:
                points[i] = (p[0] + lo * (target[0] - p[0]), p[1] + lo * (target[1] - p[1]))
                moved = True
        points = string_pull(costmap, points)
        if not moved:
            break
    return points


def plan(
    costmap: CostMap,
    start: Point,
    goal: Point,
    *,
    planner: str = "rrt",
    time_limit_s: float = 1.0,
    keep_tree: bool = False,
    seed: int | None = None,
    attempts: int = 6,
    start_tolerance_m: float = 0.0,
    iterations: int = DEFAULT_ITERATIONS,
) -> Plan:
    """Plan from ``start`` to ``goal`` (ENU, m); a ``PlanFailure`` subclass if it cannot."""
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; choose from {', '.join(PLANNERS)}")
    start = _endpoint(costmap, start, StartInObstacle, "start", start_tolerance_m)
    goal = _endpoint(costmap, goal, GoalInObstacle, "goal")
    if not _same_component(costmap, start, goal):
        raise NoPath("no free path connects start and goal on this map (they lie in different free regions)")
    if costmap.segment_free(start, goal):
        return Plan([start, goal], planner, 0.0, 0.0, path_length([start, goal]))
    if seed is not None:
        _seed_once(seed)
    return _ompl(costmap, start, goal, planner, time_limit_s, keep_tree, attempts, iterations)


class _SegmentValidator(ob.MotionValidator):  # type: ignore[misc]
    """Checks a whole motion in one vectorised pass over the grid (a third of a pixel apart), instead of
    OMPL's discrete validator calling the Python state checker once per sample."""

    def __init__(self, info: ob.SpaceInformation, costmap: CostMap) -> None:
        super().__init__(info)
        self.segment_free = costmap.segment_free

    def checkMotion(self, s1: ob.State, s2: ob.State, *_last_valid: object) -> bool:  # noqa: N802 (OMPL's name)
        return self.segment_free((s1[0], s1[1]), (s2[0], s2[1]))


_SEEDED: list[int] = []


def _seed_once(seed: int) -> None:
    """OMPL accepts one seed per process, before its first random number."""
    if not _SEEDED:
        ou.RNG.setSeed(seed)
        _SEEDED.append(seed)


def _budget(iterations: int, deadline: float) -> ob.PlannerTerminationCondition:
    """Stop after ``iterations`` checks (one per planner iteration) or at the wall-clock ``deadline``."""
    count = [0]

    def done() -> bool:
        count[0] += 1
        return count[0] > iterations or time.perf_counter() > deadline

    return ob.PlannerTerminationCondition(done)


def _ompl(
    costmap: CostMap,
    start: Point,
    goal: Point,
    planner: str,
    time_limit_s: float,
    keep_tree: bool,
    attempts: int,
    iterations: int,
) -> Plan:
    x0, x1, y0, y1 = costmap.geomap.extent_enu()
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x0)
    bounds.setHigh(0, x1)
    bounds.setLow(1, y0)
    bounds.setHigh(1, y1)
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    is_free = costmap.is_free
    setup.setStateValidityChecker(lambda state: is_free(state[0], state[1]))
    info = setup.getSpaceInformation()
    validator = _SegmentValidator(info, costmap)
    info.setMotionValidator(validator)
    a, b = space.allocState(), space.allocState()
    a[0], a[1] = start
    b[0], b[1] = goal
    setup.setStartAndGoalStates(a, b, costmap.mpp)
    chosen = PLANNERS[planner](info)
    if hasattr(chosen, "setGoalBias"):
        chosen.setGoalBias(GOAL_BIAS)
    setup.setPlanner(chosen)
    simplifier = og.PathSimplifier(info)
    best: list[Point] | None = None
    raw_length = math.inf
    tree: list[tuple[Point, Point]] = []
    solve_s = simplify_s_used = 0.0
    deadline = time.perf_counter() + time_limit_s
    for _attempt in range(attempts):
        if time.perf_counter() > deadline:
            break
        setup.clear()
        began = time.perf_counter()
        setup.solve(_budget(iterations, deadline))
        solve_s += time.perf_counter() - began
        if not setup.haveExactSolutionPath():
            continue
        began = time.perf_counter()
        path = setup.getSolutionPath()
        length = path.length()
        simplifier.reduceVertices(path)
        simplifier.partialShortcutPath(path)
        candidate = string_pull(costmap, [start, *[(s[0], s[1]) for s in path.getStates()][1:-1], goal])
        simplify_s_used += time.perf_counter() - began
        if best is None or path_length(candidate) < path_length(best):
            best, raw_length = candidate, length
            if keep_tree:
                tree = _tree(setup, info)
    if best is None:
        raise Timeout(f"{planner} found no exact path within {iterations} samples x {attempts} or {time_limit_s:g} s")
    began = time.perf_counter()
    waypoints = tighten(costmap, best)
    simplify_s_used += time.perf_counter() - began
    del setup, simplifier, validator, a, b
    return Plan(waypoints, planner, solve_s, simplify_s_used, raw_length, tree)


def _tree(setup: og.SimpleSetup, info: ob.SpaceInformation) -> list[tuple[Point, Point]]:
    data = ob.PlannerData(info)
    setup.getPlannerData(data)
    points = []
    for i in range(data.numVertices()):
        state = data.getVertex(i).getState()
        points.append((state[0], state[1]))
    edges = [(points[i], points[j]) for i in range(len(points)) for j in data.getEdges(i)]
    del data
    return edges
