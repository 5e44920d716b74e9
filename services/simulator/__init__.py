"""The executive level in simulation: a pymunk world that replaces the gateway (DESIGN.md)."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface("simulator", subscribes=(keys.WHEEL_SPEEDS, keys.ESTOP, keys.STEP_DONE), executive=True)
"""The simulator, and the hardware emulator that stands in for it (``emulator.py``, which publishes only the
referee's keys: its sensors go out on the emulated serial links)."""
