"""The planner module: the map, the cone order and the routes between cones (paper Section 5.3)."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface("planner", subscribes=(keys.POSE, keys.SONAR))
