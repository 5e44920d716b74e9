"""Which bonus cones to visit, and in what order, to minimise the RoboMagellan score (beyond the paper).

The score of a run is its time multiplied by the multiplier of every bonus
cone touched (lower is better), and the run ends at the destination. The
expected time of an order is the planned path length of its legs over the
cruise speed plus a fixed approach cost per cone (the slow last metres, the
touch and the back-off). Every subset of the bonus cones in every order is
tried (an exact search: a course has a handful of bonus cones; with 6 it is
about 2000 orders), legs that cannot be planned rule an order out.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

Point = tuple[float, float]


@dataclass(frozen=True)
class Target:
    """A cone to order: ``multiplier`` None for the destination."""

    name: str
    position: Point
    multiplier: float | None = None


@dataclass(frozen=True)
class Order:
    """The chosen visiting order (ending at the destination) and what it is expected to score."""

    cones: tuple[str, ...]
    time_s: float
    score_s: float
    length_m: float


def best_order(
    start: Point,
    targets: Sequence[Target],
    leg_length: Callable[[Point, Point], float | None],
    *,
    cruise_mps: float,
    approach_s: float,
    max_bonus: int = 6,
) -> Order:
    """The order of least expected score; ValueError if even the destination cannot be reached."""
    destinations = [t for t in targets if t.multiplier is None]
    if len(destinations) != 1:
        raise ValueError(f"a mission has exactly one destination cone, not {len(destinations)}")
    destination = destinations[0]
    bonus = sorted((t for t in targets if t.multiplier is not None), key=lambda t: t.name)[:max_bonus]
    cache: dict[tuple[Point, Point], float | None] = {}

    def length(a: Point, b: Point) -> float | None:
        if (a, b) not in cache:
            cache[(a, b)] = leg_length(a, b)
        return cache[(a, b)]

    best: Order | None = None
    for k in range(len(bonus) + 1):
        for chosen in itertools.permutations(bonus, k):
            route = [*chosen, destination]
            total, here, ok = 0.0, start, True
            for target in route:
                leg = length(here, target.position)
                if leg is None:
                    ok = False
                    break
                total += leg
                here = target.position
            if not ok:
                continue
            time_s = total / cruise_mps + approach_s * len(route)
            score = time_s * math.prod(t.multiplier for t in chosen if t.multiplier is not None)
            if best is None or score < best.score_s - 1e-9:
                best = Order(tuple(t.name for t in route), time_s, score, total)
    if best is None:
        raise ValueError(f"no route reaches the destination {destination.name!r}")
    return best
