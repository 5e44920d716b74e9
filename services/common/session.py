"""A Zenoh session built from settings (the zenoh-python examples' common.py, typed)."""

from __future__ import annotations

import json

import zenoh

from services.common.settings import ZenohMode, ZenohSettings


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` from the settings: the json5 file first, then the typed fields over it."""
    config = zenoh.Config.from_file(str(settings.config_file)) if settings.config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps(settings.mode.value))
    config.insert_json5("connect/endpoints", json.dumps(settings.connect))
    config.insert_json5("listen/endpoints", json.dumps(settings.listen))
    config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if settings.mode is ZenohMode.PEER:
        # Peers that meet at one locator learn of each other by gossip and mesh directly.
        config.insert_json5("scouting/gossip/enabled", "true")
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; ``zenoh.ZError`` if the endpoints are unusable."""
    return zenoh.open(zenoh_config(settings))
