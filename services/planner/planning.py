"""Route planning on the configuration space: a grid A* on the soft clearance cost by default, the paper's
OMPL RRT (Section 5.5) and its relatives on request.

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
3. ``astar`` (the default): A* over the 8-connected grid of free pixels, each
   move priced by its length times the soft cost of the pixel it enters
   (``CostMap.cost``), with the octile distance as heuristic (admissible:
   no pixel costs less than 1 per metre), in C (python-tcod). Complete on the
   grid and optimal for that cost; the same map and ends give the same route
   on any machine. The pixel path is then shortened by line-of-sight
   shortcuts that do not raise its cost (``shortcut``), so the route is
   any-angle where the way is open and keeps its berth where it is not.
4. For the OMPL planners, a straight line that is free is the route (the
   optimum, no sampling). Otherwise the named OMPL planner (``rrt``, ``rrtconnect``, ``rrtstar``,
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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import tcod.path
from numpy.typing import NDArray
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from schemas.catalog import PlannerFailure
from services.common.errors import ActionError
from services.planner.costmap import CostMap

ou.setLogLevel(ou.LOG_WARN)

GRID = "astar"
OMPL_PLANNERS = {
    "rrt": og.RRT,
    "rrtconnect": og.RRTConnect,
    "rrtstar": og.RRTstar,
    "informed_rrtstar": og.InformedRRTstar,
}
PLANNERS = (GRID, *OMPL_PLANNERS)
COST_UNITS = 16
"""Integer units per unit of soft cost in the grid search (python-tcod's costs are integers)."""
GREED = COST_UNITS
"""The heuristic's weight: COST_UNITS makes it the octile distance at the least cost per metre (admissible)."""
CARDINAL, DIAGONAL = 100, 141
COARSE = 2
"""The first pass searches a grid this many pixels to a cell."""
CORRIDOR = 3
"""The second pass searches the pixels within this many coarse cells of the first pass's path."""
"""A straight and a diagonal move, in hundredths of a pixel."""
Point = tuple[float, float]
GOAL_BIAS = 0.2
"""Of RRT's samples, the share drawn at the goal (OMPL's default 0.05; more gives straighter first paths)."""


class PlanFailure(ActionError):
    """A planning failure; ``code`` says which."""

    code: str = PlannerFailure.NO_PATH


class StartInObstacle(PlanFailure):
    code = PlannerFailure.START_IN_OBSTACLE


class GoalInObstacle(PlanFailure):
    code = PlannerFailure.GOAL_IN_OBSTACLE


class NoPath(PlanFailure):
    code = PlannerFailure.NO_PATH


class Timeout(PlanFailure):
    code = PlannerFailure.TIMEOUT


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
    planner: str = GRID,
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
    if planner == GRID:
        return _grid(costmap, start, goal)
    if costmap.segment_free(start, goal):
        return Plan([start, goal], planner, 0.0, 0.0, path_length([start, goal]))
    if seed is not None:
        _seed_once(seed)
    return _ompl(costmap, start, goal, planner, time_limit_s, keep_tree, attempts, iterations)


def plan_local(costmap: CostMap, start: Point, goal: Point, now_s: float, *, recent_s: float, **options: Any) -> Plan:
    """Plan on the map and the local layer as of ``now_s``; when the layer closes a way the map has open, plan
    again with only the marks the sonar saw in the last ``recent_s``: the local layer never seals a passage
    unless the sonar keeps seeing it closed. ``options`` go to ``plan``."""
    costmap.refresh(now_s)
    try:
        return plan(costmap, start, goal, **options)
    except NoPath:
        if not costmap.refresh(now_s, recent_s):
            raise
        return plan(costmap, start, goal, **options)


def _derived(costmap: CostMap, name: str, make: Callable[[CostMap], Any]) -> Any:
    """``make(costmap)``, computed once per change of the cost map's cost (``CostMap.version``)."""
    cached = costmap.cache.get(name)
    if cached is None or cached[0] != costmap.version:
        cached = (costmap.version, make(costmap))
        costmap.cache[name] = cached
    return cached[1]


def _units(costmap: CostMap) -> NDArray[np.int32]:
    """The soft cost in the search's integer units (0: not free)."""
    return np.where(costmap.free, np.rint(COST_UNITS * np.minimum(costmap.cost, 1000.0)), 0).astype(np.int32)


def _coarse(costmap: CostMap) -> NDArray[np.int32]:
    """The units on a grid COARSE times coarser, optimistic: a coarse cell is free if any of its pixels is,
    at the least cost among them. A path that exists on the pixels exists here (the search's first pass)."""
    units: NDArray[np.int32] = _derived(costmap, "units", _units)
    k = COARSE
    rows, cols = -(-units.shape[0] // k) * k, -(-units.shape[1] // k) * k
    padded = np.zeros((rows, cols), np.int32)
    padded[: units.shape[0], : units.shape[1]] = units
    blocks = padded.reshape(rows // k, k, cols // k, k).swapaxes(1, 2).reshape(rows // k, cols // k, k * k)
    masked = np.where(blocks > 0, blocks, np.iinfo(np.int32).max)
    coarse = masked.min(axis=2)
    return np.where(coarse == np.iinfo(np.int32).max, 0, coarse * k).astype(np.int32)


def _search(
    units: NDArray[np.int32] | tcod.path.SimpleGraph, s: tuple[int, int], g: tuple[int, int], greed: int
) -> NDArray[np.intp]:
    """A* from s to g over ``units`` (or a graph built from them); the cells of the path, both ends included."""
    graph = units if isinstance(units, tcod.path.SimpleGraph) else _graph_of(units, greed)
    finder = tcod.path.Pathfinder(graph)
    finder.add_root(s)
    finder.resolve(g)
    cells = np.asarray(finder.path_to(g), dtype=np.intp)
    if len(cells) == 0 or tuple(cells[0]) != tuple(s):  # unreachable: tcod gives the goal alone
        return np.zeros((0, 2), np.intp)
    return cells


def _graph_of(units: NDArray[np.int32], greed: int) -> tcod.path.SimpleGraph:
    return tcod.path.SimpleGraph(cost=units, cardinal=CARDINAL, diagonal=DIAGONAL, greed=greed)


def _grid(costmap: CostMap, start: Point, goal: Point) -> Plan:
    began = time.perf_counter()
    s, g = costmap.pixel(*start), costmap.pixel(*goal)
    assert s is not None and g is not None  # both free (moved there by _endpoint)
    units: NDArray[np.int32] = _derived(costmap, "units", _units)
    cells = _in_corridor(costmap, units, s, g)
    if len(cells) == 0:  # the coarse pass was too optimistic (a diagonal squeeze): the whole grid
        cells = _search(units, s, g, GREED)
    solve_s = time.perf_counter() - began
    if len(cells) == 0:  # cannot happen after the component check; kept as a typed failure, not a crash
        raise NoPath("the grid search found no path between start and goal")
    began = time.perf_counter()
    points = _cells_to_points(costmap, cells, start, goal)
    raw = path_length(points)
    waypoints = shortcut(costmap, points)
    return Plan(waypoints, GRID, solve_s, time.perf_counter() - began, raw)


def _in_corridor(
    costmap: CostMap, units: NDArray[np.int32], s: tuple[int, int], g: tuple[int, int]
) -> NDArray[np.intp]:
    """Coarse to fine: A* on the coarse grid, then on the pixels within CORRIDOR coarse cells of its path."""
    k = COARSE
    coarse: NDArray[np.int32] = _derived(costmap, "coarse", _coarse)
    graph = _derived(costmap, "coarse_graph", lambda c: _graph_of(_derived(c, "coarse", _coarse), GREED * k))
    path = _search(graph, (s[0] // k, s[1] // k), (g[0] // k, g[1] // k), GREED * k)
    if len(path) == 0:
        return path
    # the band round the coarse path, on the pixels, cropped to its bounding box
    r0, c0 = np.maximum(path.min(axis=0) - CORRIDOR, 0)
    r1, c1 = np.minimum(path.max(axis=0) + CORRIDOR + 1, coarse.shape)
    band = np.zeros((r1 - r0, c1 - c0), np.uint8)
    band[path[:, 0] - r0, path[:, 1] - c0] = 1
    band = cv2.dilate(band, np.ones((2 * CORRIDOR + 1, 2 * CORRIDOR + 1), np.uint8))
    fine = np.repeat(np.repeat(band, k, axis=0), k, axis=1)
    window = units[r0 * k : r1 * k, c0 * k : c1 * k]
    fine = fine[: window.shape[0], : window.shape[1]]
    cells = _search(np.where(fine > 0, window, 0).astype(np.int32), (s[0] - r0 * k, s[1] - c0 * k),
                    (g[0] - r0 * k, g[1] - c0 * k), GREED)  # fmt: skip
    return cells + np.array([r0 * k, c0 * k]) if len(cells) else cells


def _rows_cols(costmap: CostMap, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    cols = np.clip(np.floor((xy[:, 0] - costmap.corner_east) / costmap.mpp).astype(np.int64), 0, costmap.cols - 1)
    rows = np.clip(np.floor((costmap.corner_north - xy[:, 1]) / costmap.mpp).astype(np.int64), 0, costmap.rows - 1)
    return rows, cols


def _cells_to_points(costmap: CostMap, cells: NDArray[np.intp], start: Point, goal: Point) -> list[Point]:
    xs = costmap.corner_east + (cells[:, 1] + 0.5) * costmap.mpp
    ys = costmap.corner_north - (cells[:, 0] + 0.5) * costmap.mpp
    points = list(zip(xs.tolist(), ys.tolist(), strict=True))
    if len(points) == 1:
        return [start, goal]
    return [start, *points[1:-1], goal]


def shortcut(costmap: CostMap, points: list[Point]) -> list[Point]:
    """Any-angle shortcuts that keep the berth: from each kept point, jump to the farthest later point whose
    straight segment is free and whose clearance cost (the part of the cost above 1 a metre) is no more than
    that of the path it replaces (galloping, then bisection). The grid's staircase becomes straight lines;
    the length a shortcut saves (up to 8 % of a staircase) never buys a pass closer to a post."""
    if len(points) <= 2:
        return list(points)
    xy = np.asarray(points)
    steps = np.hypot(*np.diff(xy, axis=0).T)
    rows, cols = _rows_cols(costmap, xy[1:])
    cumulative = np.concatenate(([0.0], np.cumsum(steps * (costmap.cost[rows, cols] - 1.0)))).tolist()
    slack = 0.05 * costmap.mpp

    def ok(i: int, j: int) -> bool:
        if not costmap.segment_free(points[i], points[j]):
            return False
        extra = costmap.segment_cost(points[i], points[j]) - math.dist(points[i], points[j])
        return bool(extra <= (cumulative[j] - cumulative[i]) * 1.001 + slack)

    last = len(points) - 1
    out = [points[0]]
    i = 0
    while i < last:
        good, step = i + 1, 1
        bad = None
        while good < last:
            candidate = min(last, i + 2 * step)
            if ok(i, candidate):
                good, step = candidate, 2 * step
            else:
                bad = candidate
                break
        if bad is not None:
            while bad - good > 1:
                mid = (good + bad) // 2
                if ok(i, mid):
                    good = mid
                else:
                    bad = mid
        out.append(points[good])
        i = good
    return out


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


def _ompl(  # noqa: PLR0915  # OMPL's set-up, solve and simplify, step by step as its tutorials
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
    chosen = OMPL_PLANNERS[planner](info)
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
        # the path ends within a pixel of the goal: keep its last state too, so no segment is one OMPL never checked
        states = [(s[0], s[1]) for s in path.getStates()]
        candidate = string_pull(costmap, [start, *states[1:], goal] if states[-1] != goal else [start, *states[1:]])
        simplify_s_used += time.perf_counter() - began
        if not all(costmap.segment_free(p, q) for p, q in itertools.pairwise(candidate)):
            continue  # OMPL checks motions at its own resolution; a segment the cost map calls blocked is not a route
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
