"""Benchmark: simulated seconds per wall second, with and without the camera, and camera cost per frame.

Run: ``make bench-sim`` or ``.venv/bin/python tests/bench/bench_simulator.py [--seconds S]``.
Rows: the pure core (physics, MRAC, every sensor model, referee) with the
camera off and on; the same with every message published through the
service runtime onto a Zenoh session (what the simulator service does); and
the camera's render and JPEG encode per frame. Targets (issue 3): at least
200x real time without the camera; a camera frame in at most 5 ms.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from schemas.robot import RobotDescription  # noqa: E402
from services.common.geomap import load_course  # noqa: E402
from services.common.node import Node  # noqa: E402
from services.common.settings import CommonSettings, load_settings  # noqa: E402
from services.simulator import INTERFACE  # noqa: E402
from services.simulator.core import Simulation  # noqa: E402
from services.simulator.settings import BUILTIN_COURSE, SimulatorTable  # noqa: E402


def run_core(seconds: float, *, camera: bool, node: Node | None = None) -> tuple[float, int]:
    """Real-time factor and message count of ``seconds`` of simulated driving on the built-in course."""
    course, geomap = load_course(BUILTIN_COURSE)
    sim = Simulation(SimulatorTable(camera=camera), RobotDescription(), course, geomap)
    publishers = {spec.template: node.publisher(spec) for spec in INTERFACE.topics()} if node else {}
    steps = round(seconds / sim.dt)
    messages = 0
    start = time.perf_counter()
    for k in range(steps):
        if k % 5 == 0:
            sim.command(8.0 + 3.0 * math.sin(k / 300), 8.0 - 3.0 * math.sin(k / 300))
        outputs = sim.step()
        messages += len(outputs)
        if node:
            for output in outputs:
                publisher = publishers[output.spec.template]
                if output.jpeg is not None:
                    publisher.put_frame(output.message, output.jpeg)
                else:
                    publisher.put(output.message)
    wall = time.perf_counter() - start
    return seconds / wall, messages


def camera_costs(frames: int) -> tuple[list[float], list[float]]:
    """Render and encode times (ms) of ``frames`` frames from poses along the course."""
    course, geomap = load_course(BUILTIN_COURSE)
    sim = Simulation(SimulatorTable(camera=True), RobotDescription(), course, geomap)
    assert sim.camera is not None
    render, encode = [], []
    for k in range(frames):
        angle = 2 * math.pi * k / frames
        pose = (-20 + 40 * math.cos(angle), 20 + 25 * math.sin(angle), angle + math.pi / 2)
        t0 = time.perf_counter()
        image = sim.camera.render(pose, 0.5 if k % 2 else 0.0)
        t1 = time.perf_counter()
        sim.camera.encode(image)
        t2 = time.perf_counter()
        render.append((t1 - t0) * 1e3)
        encode.append((t2 - t1) * 1e3)
    return render, encode


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per row")
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    print(f"bench_simulator: built-in course, {args.seconds:g} s simulated per row, physics at 100 Hz", flush=True)
    rows = []
    for label, camera in (("core, no camera", False), ("core, camera", True)):
        print(f"  {label} ...", file=sys.stderr, flush=True)
        factor, messages = run_core(args.seconds, camera=camera)
        rows.append((label, factor, messages))
    settings = load_settings(
        CommonSettings, environ={}, overrides={"zenoh": {"connect": [], "listen": ["tcp/127.0.0.1:0"]}}
    )
    with Node("bench_simulator", settings) as node:
        for label, camera in (("core + publish, no camera", False), ("core + publish, camera", True)):
            print(f"  {label} ...", file=sys.stderr, flush=True)
            factor, messages = run_core(args.seconds, camera=camera, node=node)
            rows.append((label, factor, messages))
    print(f"{'run':28s} {'x real time':>12s} {'messages':>9s} {'msg/sim s':>10s}")
    for label, factor, messages in rows:
        print(f"{label:28s} {factor:12.1f} {messages:9d} {messages / args.seconds:10.0f}")
    print(f"  camera: {args.frames} frames ...", file=sys.stderr, flush=True)
    render, encode = camera_costs(args.frames)
    total = [r + e for r, e in zip(render, encode, strict=True)]
    print(f"{'camera frame (640x480)':28s} {'median ms':>12s} {'p95 ms':>9s}")
    for label, values in (("render", render), ("JPEG encode", encode), ("render + encode", total)):
        p95 = sorted(values)[int(0.95 * len(values))]
        print(f"{label:28s} {statistics.median(values):12.2f} {p95:9.2f}")
    no_camera = rows[0][1]
    print(
        f"targets: >= 200x without camera: {'met' if no_camera >= 200 else 'NOT met'} ({no_camera:.0f}x core); "
        f"frame <= 5 ms: {'met' if statistics.median(total) <= 5 else 'NOT met'} "
        f"({statistics.median(total):.2f} ms median)"
    )


if __name__ == "__main__":
    main()
