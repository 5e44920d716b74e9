"""The localization module: the EKF and UKF of paper Section 5.2 over IMU, wheel odometry and GNSS."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface("localization", subscribes=(keys.IMU, keys.WHEELS, keys.GPS))
