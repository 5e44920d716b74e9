"""The gateway: serial links to the microcontrollers, NMEA GPS, IMU and camera (the executive level on the robot)."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface("gateway", subscribes=(keys.WHEEL_SPEEDS, keys.ESTOP, keys.FSM_STATE), executive=True)
