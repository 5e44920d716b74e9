"""The runtime every Magellan service shares: settings, Zenoh session, typed pub/sub, actions,
conditions, registry, liveliness, clock and timers, health, clean shutdown."""
