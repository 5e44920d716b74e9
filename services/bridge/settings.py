"""Settings of the bridge service (table ``[bridge]``)."""

from __future__ import annotations

from typing import Self

from pydantic import Field, model_validator

from schemas import keys
from services.common.interface import EVERY_TOPIC
from services.common.settings import CommonSettings, Section

LATCHED = (keys.ROUTE, keys.COSTMAP, keys.FSM_STATE, keys.FSM_TRANSITION)
"""Keys whose last message (and views) a late client is sent again; never thinned."""


class BridgeTable(Section):
    """The Foxglove WebSocket server, what it streams and how often."""

    host: str = Field(
        default="127.0.0.1",
        max_length=255,
        description="Address the WebSocket server binds (0.0.0.0 on the robot, for a laptop on its Wi-Fi).",
    )
    port: int = Field(default=8765, ge=0, le=65_535, description="WebSocket port (0: a free one, logged).")
    max_rate_hz: float = Field(
        default=10.0, gt=0.0, le=1000.0, description="Each key is streamed at most this often (its views too), Hz."
    )
    camera_rate_hz: float = Field(
        default=2.0, gt=0.0, le=100.0, description="Camera frames streamed per second (a JPEG is ~30 kB), Hz."
    )
    rates_hz: dict[str, float] = Field(
        default_factory=dict,
        max_length=64,
        description="Per key template (e.g. 'state/pose'), a rate of its own instead of max_rate_hz, Hz.",
    )
    queue_length: int = Field(
        default=2000, ge=10, le=1_000_000, description="Samples waiting for the bridge's worker; beyond, dropped."
    )
    action_timeout_s: float = Field(
        default=10.0, gt=0.0, le=120.0, description="A Foxglove service call waits this long for its action."
    )
    resend_s: float = Field(
        default=5.0,
        gt=0.0,
        le=600.0,
        description="The last route, cost map and FSM state are sent again this often (a client that joins late).",
    )

    def rate_hz(self, spec: keys.KeySpec) -> float | None:
        """How often ``spec`` is streamed at most, Hz (None: every message: a key sent on change, or latched)."""
        if spec in LATCHED or spec.rate_hz is None:
            return None
        rate = self.rates_hz.get(spec.template.removeprefix(f"{keys.ROOT}/{{robot}}/"))
        if rate is None:
            rate = self.camera_rate_hz if spec is keys.CAMERA else self.max_rate_hz
        return rate


class BridgeSettings(CommonSettings):
    """Settings of ``magellan run bridge``."""

    bridge: BridgeTable = Field(default_factory=BridgeTable)

    @model_validator(mode="after")
    def _thin_in_zenoh(self) -> Self:
        """The streaming rates become the session's ingress downsampling, so that what would be thinned anyway
        never reaches Python (a key of several publishers, ``{service}``, shares one limit)."""
        limits = {spec.pattern(robot=self.robot): rate for spec in EVERY_TOPIC
                  if (rate := self.bridge.rate_hz(spec)) is not None}  # fmt: skip
        self.zenoh.downsampling_hz = {**limits, **self.zenoh.downsampling_hz}
        return self
