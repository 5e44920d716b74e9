"""Benchmark: OMPL route planning time and path quality against a grid-optimal path (issue 7).

Run: ``make bench`` or ``.venv/bin/python tests/bench/bench_planner.py [--maps N] [--routes N]``.

Cases: the legs of every shipped course (start, then its cones in order) and
random 300 m routes on generated 300 m x 300 m maps at 0.25 m per pixel
(rectangles and discs, 15 % covered). For each planner: planning time (median
and p95, simplification included), success, and path length over the
grid-optimal path: 8-connected A* on the same configuration space with
line-of-sight shortcutting, computed here. Targets: at most 50 ms median for a
300 m route; at most 1.05 times grid-optimal; success wherever a path exists.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import math
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from schemas.files import GeoPoint, MapGeoreference  # noqa: E402
from services.common.geomap import GeoMap, geodetic_to_enu, load_course  # noqa: E402
from services.planner.costmap import CostMap  # noqa: E402
from services.planner.planning import PlanFailure, path_length, plan, string_pull  # noqa: E402
from services.simulator.settings import COURSES  # noqa: E402

INFLATION_M = 0.75


def generated_map(seed: int, size_m: float = 300.0, mpp: float = 0.25, coverage: float = 0.15) -> GeoMap:
    """A random obstacle field, north-up, its corner at ENU (0, size)."""
    rng = np.random.default_rng(seed)
    n = round(size_m / mpp)
    image = np.full((n, n), 255, np.uint8)
    while (image < 128).mean() < coverage:
        x, y = rng.integers(0, n, size=2)
        if rng.random() < 0.5:
            w, h = rng.integers(round(4 / mpp), round(30 / mpp), size=2)
            cv2.rectangle(image, (int(x), int(y)), (int(x + w), int(y + h)), 0, -1)
        else:
            cv2.circle(image, (int(x), int(y)), int(rng.integers(round(1 / mpp), round(8 / mpp))), 0, -1)
    origin = GeoPoint(latitude_deg=37.0, longitude_deg=-122.0)
    georef = MapGeoreference(image="generated.png", origin=origin, metres_per_pixel=mpp)
    return GeoMap(georef, image, origin, 0.0, size_m)


def astar(costmap: CostMap, start: tuple[float, float], goal: tuple[float, float]) -> list[tuple[float, float]] | None:
    """8-connected A* on the free pixels, then line-of-sight shortcutting: the grid-optimal reference."""
    free = costmap.free
    rows, cols = free.shape
    s, g = costmap.pixel(*start), costmap.pixel(*goal)
    if s is None or g is None or not free[s] or not free[g]:
        return None
    flat_free = free.ravel()
    goal_index = g[0] * cols + g[1]
    gr, gc = g
    cost = np.full(rows * cols, np.inf)
    parent = np.full(rows * cols, -1, np.int64)
    start_index = s[0] * cols + s[1]
    cost[start_index] = 0.0
    root2 = math.sqrt(2.0)
    moves = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0), (-1, -1, root2), (-1, 1, root2), (1, -1, root2),
             (1, 1, root2)]  # fmt: skip
    frontier = [(0.0, start_index)]
    closed = np.zeros(rows * cols, bool)
    while frontier:
        _, index = heapq.heappop(frontier)
        if closed[index]:
            continue
        if index == goal_index:
            break
        closed[index] = True
        r, c = divmod(index, cols)
        base = cost[index]
        for dr, dc, step in moves:
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols:
                k = nr * cols + nc
                if flat_free[k] and not closed[k] and base + step < cost[k]:
                    cost[k] = base + step
                    parent[k] = index
                    dx, dy = abs(nr - gr), abs(nc - gc)
                    h = max(dx, dy) + (root2 - 1.0) * min(dx, dy)
                    heapq.heappush(frontier, (cost[k] + h, k))
    if not closed[goal_index] and parent[goal_index] < 0:
        return None
    cells = []
    index = goal_index
    while index >= 0:
        cells.append(costmap.centre(*divmod(int(index), cols)))
        index = int(parent[index]) if index != start_index else -1
    cells.reverse()
    return string_pull(costmap, [start, *cells[1:-1], goal])


def cases(args: argparse.Namespace) -> list[tuple[str, CostMap, tuple[float, float], tuple[float, float]]]:
    out = []
    for course_file in sorted(COURSES.glob("*.toml")):
        course, geomap = load_course(course_file)
        costmap = CostMap(geomap, INFLATION_M)
        points = [(course.start.x_m, course.start.y_m)]
        points += [geodetic_to_enu(c.position.latitude_deg, c.position.longitude_deg, course.origin)
                   for c in course.mission.cones]  # fmt: skip
        for a, b in itertools.pairwise(points):
            out.append((f"{course.name}", costmap, a, b))
    for seed in range(args.maps):
        costmap = CostMap(generated_map(seed), INFLATION_M)
        rng = np.random.default_rng(100 + seed)
        found = 0
        while found < args.routes:
            a = (float(rng.uniform(5, 60)), float(rng.uniform(5, 295)))
            b = (float(rng.uniform(240, 295)), float(rng.uniform(5, 295)))
            if costmap.is_free(*a) and costmap.is_free(*b) and math.dist(a, b) >= 230:
                out.append((f"generated-{seed}", costmap, a, b))
                found += 1
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, default=3, help="generated 300 m maps")
    parser.add_argument("--routes", type=int, default=4, help="routes per generated map")
    parser.add_argument("--planners", default="rrt,rrtconnect", help="comma-separated planner names")
    args = parser.parse_args()
    print("  building maps ...", file=sys.stderr, flush=True)
    todo = cases(args)
    print(f"bench_planner: {len(todo)} routes ({args.maps} generated 300 m maps at 0.25 m/px, shipped courses); "
          f"inflation {INFLATION_M} m")  # fmt: skip
    references = []
    for k, (name, costmap, a, b) in enumerate(todo):
        print(f"  A* reference {k + 1}/{len(todo)} ({name}) ...", file=sys.stderr, flush=True)
        began = time.perf_counter()
        ref = astar(costmap, a, b)
        references.append((ref, time.perf_counter() - began))
    header = f"{'planner':12s} {'routes':>6s} {'ok':>4s} {'median ms':>10s} {'p95 ms':>8s} {'ratio med':>10s} "
    print(header + f"{'ratio max':>10s} {'>1.05':>6s} {'A* s med':>9s}")
    for name in args.planners.split(","):
        times, ratios, ok = [], [], 0
        for k, (label, costmap, a, b) in enumerate(todo):
            print(f"  {name} {k + 1}/{len(todo)} ({label}) ...", file=sys.stderr, flush=True)
            ref, _ = references[k]
            began = time.perf_counter()
            try:
                result = plan(costmap, a, b, planner=name, time_limit_s=2.0)
            except PlanFailure as error:
                print(f"    failed: {error}", file=sys.stderr)
                continue
            times.append(time.perf_counter() - began)
            ok += 1
            if ref is not None:
                ratios.append(result.length_m / path_length(ref))
        p95 = float(np.percentile(times, 95)) if times else math.nan
        over = sum(r > 1.05 for r in ratios)
        reference_s = statistics.median(t for _, t in references)
        print(f"{name:12s} {len(todo):6d} {ok:4d} {1000 * statistics.median(times):10.1f} {1000 * p95:8.1f} "
              f"{statistics.median(ratios):10.3f} {max(ratios):10.3f} {over:6d} {reference_s:9.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
