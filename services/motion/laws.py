"""The control laws of the paper's Section 5.3, one function per equation, no state.

Frames: ENU, yaw counter-clockwise from east; the robot's body x forward,
y left. Angles in radians; speeds in m/s and rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


def wrap(angle: float) -> float:
    """The angle in (-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def tracking_error(
    robot: tuple[float, float, float], reference: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Eq. 7: the virtual robot's pose in the real robot's frame, (e1 along, e2 across, e3 heading)."""
    x, y, theta = robot
    xr, yr, theta_r = reference
    dx, dy = xr - x, yr - y
    c, s = math.cos(theta), math.sin(theta)
    return c * dx + s * dy, -s * dx + c * dy, wrap(theta_r - theta)


@dataclass(frozen=True)
class Gains:
    """K1, K2, K3 of Eq. 8 (positive)."""

    k1: float = 1.0
    k2: float = 2.0
    k3: float = 2.0


def tracking_law(error: tuple[float, float, float], v_r: float, omega_r: float, gains: Gains) -> tuple[float, float]:
    """Eq. 8: v = v_r cos(e3) + K1 e1; omega = omega_r + v_r K2 e2 + K3 sin(e3)."""
    e1, e2, e3 = error
    return v_r * math.cos(e3) + gains.k1 * e1, omega_r + v_r * gains.k2 * e2 + gains.k3 * math.sin(e3)


def lyapunov(error: tuple[float, float, float], gains: Gains) -> float:
    """Eq. 9: V0 = (e1^2 + e2^2) / 2 + (1 - cos e3) / K2."""
    e1, e2, e3 = error
    return 0.5 * (e1 * e1 + e2 * e2) + (1.0 - math.cos(e3)) / gains.k2


def past_segment_end(robot_xy: tuple[float, float], end: tuple[float, float], alpha: float) -> bool:
    """Eq. 11 negated: the robot has passed the segment's end point P_b (x^b >= 0 in the frame at P_b)."""
    return math.cos(alpha) * (robot_xy[0] - end[0]) + math.sin(alpha) * (robot_xy[1] - end[1]) >= 0.0


def deformation(
    ranges_m: Sequence[float], angles_rad: Sequence[float], zone_m: Sequence[float]
) -> tuple[float, float, list[float]]:
    """The DVZ's deformation (Fig. 9): per sensor the intrusion ``max(0, d_h - d)`` into the undeformed zone
    ``d_h``; their sum as a vector pointing away from the intrusions: (modulus f, orientation sigma, intrusions).
    """
    fx = fy = 0.0
    intrusions = []
    for d, beta, d_h in zip(ranges_m, angles_rad, zone_m, strict=True):
        delta = max(0.0, d_h - d) if math.isfinite(d) else 0.0
        intrusions.append(delta)
        fx -= delta * math.cos(beta)
        fy -= delta * math.sin(beta)
    return math.hypot(fx, fy), math.atan2(fy, fx), intrusions


def dvz_update(v_r: float, omega_r: float, f: float, sigma: float, k_t: float, k_r: float) -> tuple[float, float]:
    """Eq. 12: the virtual robot's velocities deformed, v += K_t f cos(sigma), omega += K_r sin(sigma)."""
    return v_r + k_t * f * math.cos(sigma), omega_r + k_r * math.sin(sigma)


def approach_law(distance_m: float, bearing_rad: float, k_d: float, k_psi: float) -> tuple[float, float]:
    """Eq. 13: v = K_d D, omega = K_psi psi."""
    return k_d * distance_m, k_psi * bearing_rad


def saturate(left: float, right: float, limit: float) -> tuple[float, float]:
    """Scale both wheels down together so neither exceeds ``limit``: the path's curvature is kept."""
    peak = max(abs(left), abs(right))
    if peak <= limit or peak == 0.0:
        return left, right
    scale = limit / peak
    return left * scale, right * scale
