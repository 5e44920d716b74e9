"""The organizational level: the FSM description file and its interpreter (paper Sections 4 and 5.1)."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface(
    "orchestrator",
    subscribes=(keys.BUTTONS, keys.ESTOP, keys.CONDITION, keys.HEALTH),
    watches=(keys.ALIVE,),
    queries=(keys.ACTION, keys.REGISTRY),
)
