"""Settings of the bridge service (table ``[bridge]``)."""

from __future__ import annotations

from pydantic import Field

from services.common.settings import CommonSettings, Section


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


class BridgeSettings(CommonSettings):
    """Settings of ``magellan run bridge``."""

    bridge: BridgeTable = Field(default_factory=BridgeTable)
