"""The executive level in simulation: a pymunk world that replaces the gateway (DESIGN.md)."""
