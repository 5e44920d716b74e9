"""Model reference adaptive control of one wheel's speed (paper Section 5.3, Eqs. 14-25).

The plant is the first-order propulsion model of Eq. 14, G(s) = h / (s + a),
from motor voltage u to wheel speed phi (rad/s). The reference model of
Eq. 15, G_m(s) = h_m / (s + a_m), says how the wheel should answer a
setpoint phi*. The control law of Eq. 24 is u_k = rho1 phi*_k - rho2 phi_k,
and the adaptation law (Eqs. 20-21, discretised as Eq. 25) moves rho1 and
rho2 so that the tracking error e = phi - phi_m of Eq. 17 decays while the
Lyapunov function of Eq. 18 does not grow.

Sign of the rho2 update: Eq. 25 as printed has ``rho2_k = rho2_{k-1} -
T gamma phi e``, which contradicts Eq. 21 (``d rho2/dt = +gamma phi e``) and
the derivation of Eq. 19: with the minus sign dV/dt gains a positive term
and the loop diverges. We follow Eqs. 19-21 (plus sign); the unit tests
show V decreasing with it.

Beyond the paper, as any field controller needs: the voltage saturates at
``u_max_v``; adaptation freezes while the output is saturated (no
parameter windup) and while the setpoint is zero (nothing to learn, and a
stopped robot must not drift its gains); rho1 and rho2 are projected onto
bounds. The reference model is discretised exactly (zero-order hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.robot import Drive
from services.common.kinematics import PlantParams


@dataclass(frozen=True)
class MracParams:
    """Design of the controller (``for_drive`` builds it from the robot description)."""

    h_m: float
    """Reference model gain (Eq. 15), 1/s; h_m = a_m gives unit steady-state gain."""
    a_m: float
    """Reference model pole (Eq. 15), 1/s: the wheel should settle in about 4/a_m s."""
    gamma: float
    """Adaptation gain gamma (Eqs. 20-21); the paper's T_v gamma is gamma times the period."""
    u_max_v: float
    """Motor voltage limit, V."""
    rho1_init: float
    """Initial rho1 (Eq. 16: h_m / h for the nominal plant)."""
    rho2_init: float
    """Initial rho2 (Eq. 16: (a_m - a) / h for the nominal plant)."""
    rho1_bounds: tuple[float, float] = (0.05, 10.0)
    rho2_bounds: tuple[float, float] = (-2.0, 5.0)

    @classmethod
    def for_drive(cls, drive: Drive) -> MracParams:
        """The robot description's speed loop, started at Eq. 16's rho for its nominal plant."""
        return cls.for_plant(
            PlantParams(drive.nominal_h, drive.nominal_a),
            h_m=drive.reference_h,
            a_m=drive.reference_a,
            gamma=drive.gamma,
            u_max_v=drive.max_voltage_v,
        )

    @classmethod
    def for_plant(cls, plant: PlantParams, *, h_m: float, a_m: float, gamma: float, u_max_v: float) -> MracParams:
        """Parameters whose initial rho match the ideal values of Eq. 16 for ``plant``."""
        return cls(h_m, a_m, gamma, u_max_v, rho1_init=h_m / plant.h, rho2_init=(a_m - plant.a) / plant.h)


@dataclass
class MracWheel:
    """The adaptive speed controller of one wheel; call ``step`` once per control period."""

    params: MracParams
    rho1: float = math.nan
    rho2: float = math.nan
    phi_m: float = 0.0
    """Reference model output, rad/s."""
    saturated: bool = False

    def __post_init__(self) -> None:
        if math.isnan(self.rho1):
            self.rho1 = self.params.rho1_init
        if math.isnan(self.rho2):
            self.rho2 = self.params.rho2_init

    def error(self, phi: float) -> float:
        """Eq. 17: e = phi - phi_m."""
        return phi - self.phi_m

    def lyapunov(self, phi: float, plant: PlantParams) -> float:
        """Eq. 18 for a known plant (used by tests and identification, not by control)."""
        p, h = self.params, plant.h
        e = self.error(phi)
        return 0.5 * (
            e**2 + (h * self.rho2 + plant.a - p.a_m) ** 2 / (h * p.gamma) + (h * self.rho1 - p.h_m) ** 2 / (h * p.gamma)
        )

    def step(self, setpoint: float, phi: float, dt: float) -> float:
        """One control period: adapt (Eq. 25), compute the voltage (Eq. 24), advance the reference model."""
        p = self.params
        e = self.error(phi)
        if not self.saturated and setpoint != 0.0:
            gain = dt * p.gamma  # the paper's T_v gamma
            self.rho1 = _clip(self.rho1 - gain * setpoint * e, p.rho1_bounds)  # Eq. 25, first line
            self.rho2 = _clip(self.rho2 + gain * phi * e, p.rho2_bounds)  # Eq. 25 with Eq. 21's sign
        u = self.rho1 * setpoint - self.rho2 * phi  # Eq. 24
        self.saturated = abs(u) > p.u_max_v
        u = max(-p.u_max_v, min(p.u_max_v, u))
        decay = math.exp(-p.a_m * dt)  # Eq. 15, exact zero-order hold
        self.phi_m = decay * self.phi_m + (p.h_m / p.a_m) * (1.0 - decay) * setpoint
        return u

    def reset_reference(self, phi: float) -> None:
        """Restart the reference model at the measured speed (after a stop or a reconnect)."""
        self.phi_m = phi


def _clip(value: float, bounds: tuple[float, float]) -> float:
    return max(bounds[0], min(bounds[1], value))
