"""The simulator service: runs the pure ``Simulation`` core in real time (or faster) on Zenoh.

Publishes every sensor key the gateway publishes, at the same rates and on
the same schemas, plus the simulation-only keys (clock, ground truth,
referee). Reads wheel-speed setpoints and the e-stop like the gateway does.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, JsonValue

from schemas import keys
from schemas.catalog import Press
from services.common.errors import ActionError
from services.common.geomap import load_course
from services.common.node import Node
from services.common.service import Flag, service_main
from services.simulator.core import Simulation
from services.simulator.settings import SimulatorSettings

NAME = "simulator"
log = logging.getLogger(__name__)
PUBLISHED = (
    keys.GPS,
    keys.IMU,
    keys.WHEELS,
    keys.SONAR,
    keys.BUMPER,
    keys.BUTTONS,
    keys.CAMERA,
    keys.SIM_CLOCK,
    keys.GROUND_TRUTH,
    keys.REFEREE,
)


class SimulatorRunner:
    """Owns the simulation and paces it against the wall clock."""

    def __init__(self, node: Node, sim: Simulation, speed: float) -> None:
        self.node, self.sim, self.speed = node, sim, speed
        self.inbox: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.publishers = {spec.template: node.publisher(spec) for spec in PUBLISHED}
        self.paused = threading.Event()
        self.steps_per_wall_s = 0.0

    def _drain(self) -> None:
        while True:
            try:
                kind, value = self.inbox.get_nowait()
            except queue.Empty:
                return
            if kind == "command":
                self.sim.command(value.left_rps, value.right_rps)
            elif kind == "estop":
                self.sim.set_estop(value.engaged)
            elif kind == "press":
                self.sim.press(value)

    def run(self, stop: threading.Event) -> None:
        """The simulation loop (the node's worker)."""
        wall0, sim0 = time.monotonic(), self.sim.t_s
        last_report, steps_at_report = wall0, 0
        while not stop.is_set():
            if self.paused.is_set():
                stop.wait(0.05)
                wall0, sim0 = time.monotonic(), self.sim.t_s
                continue
            self._drain()
            for output in self.sim.step():
                publisher = self.publishers[output.spec.template]
                if output.jpeg is not None:
                    publisher.put_frame(output.message, output.jpeg)
                else:
                    publisher.put(output.message)
            if self.speed > 0:
                ahead = wall0 + (self.sim.t_s - sim0) / self.speed - time.monotonic()
                if ahead > 0.001:
                    stop.wait(ahead)
            now = time.monotonic()
            if now - last_report >= 5.0:
                rate = (self.sim.steps - steps_at_report) * self.sim.dt / (now - last_report)
                log.info("sim time %.1f s, %.1fx real time", self.sim.t_s, rate)
                last_report, steps_at_report = now, self.sim.steps


def build(node: Node, settings: SimulatorSettings) -> None:
    """Load the course and declare the simulator's keys and actions."""
    table = settings.simulator
    course, geomap = load_course(table.course)
    sim = Simulation(table, course, geomap)
    runner = SimulatorRunner(node, sim, table.speed)
    log.info(
        "course %s (%s), seed %d, speed %s",
        course.name,
        Path(table.course).name,
        table.seed,
        f"{table.speed:g}x" if table.speed > 0 else "as fast as possible",
    )
    node.subscribe(keys.WHEEL_SPEEDS, lambda message: runner.inbox.put(("command", message)))
    node.subscribe(keys.ESTOP, lambda message: runner.inbox.put(("estop", message)))

    def press(params: Press) -> dict[str, JsonValue]:
        runner.inbox.put(("press", params.button))
        return {"button": params.button, "sim_time_s": sim.t_s}

    def pause(_params: BaseModel) -> dict[str, JsonValue]:
        runner.paused.set()
        return {"sim_time_s": sim.t_s}

    def resume(_params: BaseModel) -> dict[str, JsonValue]:
        if not runner.paused.is_set():
            raise ActionError("the simulation is not paused", code="not_paused")
        runner.paused.clear()
        return {"sim_time_s": sim.t_s}

    def status(_params: BaseModel) -> dict[str, JsonValue]:
        return sim.status(paused=runner.paused.is_set())

    node.serve("press", press)
    node.serve("pause", pause)
    node.serve("resume", resume)
    node.serve("status", status)
    node.worker(runner.run, name="physics")


FLAGS = {
    "--course": Flag("simulator.course", str, "course file (default: the built-in course)"),
    "--speed": Flag("simulator.speed", float, "real-time factor; 0 runs as fast as possible"),
    "--seed": Flag("simulator.seed", int, "seed of every random draw"),
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator service."""
    return service_main(NAME, SimulatorSettings, build, argv, description=__doc__ or "", flags=FLAGS)
