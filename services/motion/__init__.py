"""The motion module: trajectory tracking, DVZ obstacle avoidance, approach, back-up (paper Section 5.3)."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface(
    "motion",
    subscribes=(keys.POSE, keys.SONAR, keys.TARGET, keys.BUMPER, keys.ROUTE, keys.ESTOP),
    watches=(keys.ALIVE,),
)
