"""Where IMU samples come from: a small interface, so another IMU needs one class and no other change.

The robot's IMU sits on the sensor board's I2C bus; the firmware reads it at
100 Hz and sends IMU frames (``protocol.ImuSample``: the sensor's own axes,
rad/s, m/s^2, microtesla). ``SensorBoardImu`` hands those frames on. An IMU
wired to the Pi itself (I2C or USB) would implement ``ImuSource`` with a
worker loop that reads it and calls ``deliver``; the gateway core turns each
sample into the body-frame ``Imu`` message either way.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Protocol

from services.executive.protocol import ImuSample

Deliver = Callable[[ImuSample], None]


class ImuSource(Protocol):
    """A source of raw IMU samples."""

    name: str

    def bind(self, deliver: Deliver) -> None:
        """Call ``deliver`` with every sample from now on."""

    def worker(self) -> Callable[[threading.Event], None] | None:
        """A loop to run on its own thread, or None when samples arrive some other way."""


class SensorBoardImu:
    """The IMU behind the sensor board: samples arrive as frames on that link."""

    name = "sensor_board"

    def __init__(self) -> None:
        self._deliver: Deliver | None = None

    def bind(self, deliver: Deliver) -> None:
        self._deliver = deliver

    def worker(self) -> Callable[[threading.Event], None] | None:
        return None

    def on_frame(self, frame: ImuSample) -> None:
        """An IMU frame from the sensor board."""
        if self._deliver is not None:
            self._deliver(frame)
