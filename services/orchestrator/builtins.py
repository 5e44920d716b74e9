"""The orchestrator's built-in actions and conditions: timers, counters, buttons, always, failures.

They need no module and no alias: a file uses them by name
(``timer_start(name: approach, seconds: 30)``). An alias of the same name
in the file shadows a built-in.
"""

from __future__ import annotations

from pydantic import Field

from schemas.catalog import NoParams, Params

BUILTIN_SERVICE = "fsm"


class TimerStart(Params):
    """Start (or restart) a named timer."""

    name: str = Field(min_length=1, max_length=64)
    seconds: float = Field(gt=0.0, le=86_400.0)


class Named(Params):
    """A named timer or counter."""

    name: str = Field(min_length=1, max_length=64)


class CounterAdd(Params):
    """Add to a named counter."""

    name: str = Field(min_length=1, max_length=64)
    amount: int = Field(default=1, ge=-1_000_000, le=1_000_000)


class CounterAtLeast(Params):
    """A counter has reached a value."""

    name: str = Field(min_length=1, max_length=64)
    value: int = Field(ge=-1_000_000, le=1_000_000)


class Log(Params):
    """A line in the orchestrator's log and in the transition reason."""

    message: str = Field(max_length=256)


class Change(Params):
    """The transition of a rule."""

    next_state: str = Field(min_length=1, max_length=64)


class ActionFailedParams(Params):
    """An entry action of this state failed (optionally: which alias)."""

    action: str | None = Field(default=None, max_length=64)


BUILTIN_ACTIONS: dict[str, tuple[type[Params], str]] = {
    "timer_start": (TimerStart, "Start a named timer of the given seconds."),
    "timer_stop": (Named, "Stop a named timer."),
    "counter_add": (CounterAdd, "Add to a named counter (created at 0)."),
    "counter_reset": (Named, "Set a named counter to 0."),
    "log": (Log, "Write a line to the orchestrator's log."),
}
BUILTIN_CONDITIONS: dict[str, tuple[type[Params], str]] = {
    "always": (NoParams, "Holds on entry: an unconditional rule."),
    "timer_expired": (Named, "A named timer ran out."),
    "counter_at_least": (CounterAtLeast, "A named counter reached a value."),
    "start_pressed": (NoParams, "The start button (sensors/buttons)."),
    "stop_pressed": (NoParams, "The stop button (sensors/buttons)."),
    "action_failed": (ActionFailedParams, "An entry action of the current state failed."),
}
CHANGE = "change"
LAST_STATE = "last_state"
SAFE_STOP = "safe_stop"
"""The state every state falls to on an e-stop or a lost service; only the resume action leaves it."""
