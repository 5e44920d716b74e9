"""The executive level's speed loop: setpoints in, motor voltages out, with watchdog and e-stop.

Shared by the gateway (real motors) and the simulator (the Eq. 14 plant), so
both stop the robot the same way: a command stream older than
``watchdog_timeout_s`` or an engaged e-stop forces both setpoints to zero
and the MRAC brakes the wheels to rest. The e-stop latches until an
explicit release.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from schemas.robot import Drive
from services.common.kinematics import NS_PER_S
from services.executive.mrac import MracParams, MracWheel


@dataclass(frozen=True)
class ExecutiveParams:
    """Limits of the speed loop."""

    watchdog_timeout_s: float
    """Setpoints older than this stop the motors, s."""
    max_wheel_speed_rps: float
    """Setpoints are clamped to this magnitude, rad/s."""

    @classmethod
    def for_drive(cls, drive: Drive) -> ExecutiveParams:
        """The robot description's limits."""
        return cls(drive.watchdog_timeout_s, drive.max_wheel_rps)


@dataclass
class SpeedController:
    """Two MRAC wheels behind a command watchdog and an e-stop latch."""

    params: ExecutiveParams
    left: MracWheel
    right: MracWheel
    setpoint_left: float = 0.0
    setpoint_right: float = 0.0
    last_command_ns: int | None = None
    estop: bool = False
    counters: dict[str, int] = field(default_factory=lambda: {"watchdog_trips": 0, "clamped": 0, "ignored_estop": 0})
    _tripped: bool = True

    @classmethod
    def create(cls, params: ExecutiveParams, left: MracParams, right: MracParams) -> SpeedController:
        """A controller at rest, waiting for its first command."""
        return cls(params, MracWheel(left), MracWheel(right))

    def command(self, now_ns: int, left_rps: float, right_rps: float) -> None:
        """A new setpoint pair (from the wheel-speed key); ignored while the e-stop is engaged."""
        if self.estop:
            self.counters["ignored_estop"] += 1
            return
        limit = self.params.max_wheel_speed_rps
        if abs(left_rps) > limit or abs(right_rps) > limit:
            self.counters["clamped"] += 1
        self.setpoint_left = max(-limit, min(limit, left_rps))
        self.setpoint_right = max(-limit, min(limit, right_rps))
        self.last_command_ns = now_ns

    def set_estop(self, engaged: bool) -> None:
        """Engage or release the e-stop latch; engaging drops the current setpoints."""
        self.estop = engaged
        if engaged:
            self.setpoint_left = self.setpoint_right = 0.0
            self.last_command_ns = None

    def stopped(self, now_ns: int) -> bool:
        """Whether the motors are being held at zero (e-stop, or no fresh command)."""
        if self.estop or self.last_command_ns is None:
            return True
        return now_ns - self.last_command_ns > self.params.watchdog_timeout_s * NS_PER_S

    def update(self, now_ns: int, phi_left: float, phi_right: float, dt: float) -> tuple[float, float]:
        """One control period: (left, right) motor voltages for the measured wheel speeds."""
        if self.stopped(now_ns):
            if not self._tripped:
                self.counters["watchdog_trips"] += 0 if self.estop else 1
                self._tripped = True
            target_left = target_right = 0.0
        else:
            if self._tripped:
                self.left.reset_reference(phi_left)
                self.right.reset_reference(phi_right)
                self._tripped = False
            target_left, target_right = self.setpoint_left, self.setpoint_right
        return self.left.step(target_left, phi_left, dt), self.right.step(target_right, phi_right, dt)
