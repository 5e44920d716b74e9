"""The bridge: the running robot live in Foxglove (every key, the standard views, buttons as services)."""

from schemas import keys
from services.common.interface import EVERY_TOPIC, Interface

INTERFACE = Interface("bridge", subscribes=EVERY_TOPIC, queries=(keys.ACTION,))
