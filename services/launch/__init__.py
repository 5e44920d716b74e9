"""Launching the stack: profiles, the launcher, the recorder, ``magellan sim`` and the evaluations."""

from schemas import keys
from services.common.interface import Interface

INTERFACE = Interface("launcher", subscribes=(keys.HEALTH, keys.FSM_STATE, keys.REFEREE))
"""What ``magellan up`` and ``magellan sim`` read live (besides the recorder, which records every key)."""
