"""Benchmark: the main job, a full `magellan sim` of the built-in course (issues 10 and 21).

Run: ``make bench`` or ``.venv/bin/python tests/bench/bench_main.py [--speed X] [--course FILE]``.
Prints wall time, simulated time, the real-time factor, whether every cone
was touched, and the CPU seconds each service used. By default the run is in
lockstep as fast as the services keep up (``--speed 0``): the same seed gives
the same run at any pace, so the figures are the stack's cost, not the
machine's luck. Targets on this 2-core machine: the built-in course in at most
90 s wall (issue 10); at least 12x real time (issue 21).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--speed", type=float, default=0.0, help="0: lockstep as fast as the services keep up")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--course", type=Path, default=None)
    args = parser.parse_args()
    magellan = Path(sys.executable).with_name("magellan")
    with tempfile.TemporaryDirectory() as tmp:
        command = [
            str(magellan),
            "sim",
            "--json",
            "--speed",
            f"{args.speed:g}",
            "--seed",
            str(args.seed),
            "--no-bridge",
        ]
        command += ["--run-dir", str(Path(tmp) / "run")] + (["--course", str(args.course)] if args.course else [])
        print(f"  running {' '.join(command[1:])} ...", file=sys.stderr, flush=True)
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=900)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    touched = [c["name"] for c in result["cones"] if c["touched"]]
    print(f"bench_main: course {result['course']}, speed {args.speed:g}, seed {args.seed}")
    print(
        f"{'wall s':>8s} {'sim s':>7s} {'x real time':>12s} {'cones touched':>14s} {'score s':>8s} {'collisions':>11s}"
    )
    score = "-" if result["score_s"] is None else f"{result['score_s']:.1f}"
    print(f"{result['wall_s']:8.1f} {result['sim_time_s']:7.1f} {result['sim_time_s'] / result['wall_s']:12.2f} "
          f"{len(touched):>8d} of {len(result['cones'])} {score:>8s} {result['collisions']:11d}")  # fmt: skip
    print(f"{'service':14s} {'CPU s':>7s} {'CPU % of wall':>14s} {'CPU ms per sim s':>17s}")
    for name, seconds in sorted(result["cpu_s"].items(), key=lambda kv: -kv[1]):
        print(f"{name:14s} {seconds:7.1f} {100 * seconds / result['wall_s']:14.1f} "
              f"{1e3 * seconds / result['sim_time_s']:17.1f}")  # fmt: skip
    total = sum(result["cpu_s"].values())
    print(f"{'all':14s} {total:7.1f} {100 * total / result['wall_s']:14.1f} {1e3 * total / result['sim_time_s']:17.1f}")
    factor = result["sim_time_s"] / result["wall_s"]
    print(
        f"targets: <= 90 s wall: {'met' if result['wall_s'] <= 90 else 'NOT met'} ({result['wall_s']:.0f} s); "
        f">= 12x real time: {'met' if factor >= 12 else 'NOT met'} ({factor:.1f}x; at this CPU per simulated second "
        f"two cores allow at most {2e3 / (1e3 * total / result['sim_time_s']):.1f}x)"
    )
    return 0 if result["destination_touched"] else 1


if __name__ == "__main__":
    sys.exit(main())
