"""What a service declares it uses of the key registry (``schemas/keys.py``).

Each service package declares one ``INTERFACE`` in its ``__init__.py``: the
topics it subscribes, the liveliness tokens it watches and the queryables
it calls. What it may publish follows from the registry: the keys whose
``publisher`` is the service, the per-service keys every node has, and for
the executive level (the gateway, or the simulator standing in for it) the
executive's keys. The node refuses a subscription or a publisher outside the
declaration, and ``magellan keys`` (docs/architecture.md's table) is built
from the declarations, so the table cannot drift from the code.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import keys
from schemas.keys import KeySpec

EVERY_SERVICE = "{service}"
"""The publisher of the per-service keys (health, conditions, actions, registry, liveliness): each service."""
NODE_SUBSCRIBES: tuple[KeySpec, ...] = (keys.SIM_CLOCK,)
"""Subscribed by the node itself, in any service (``sim/clock`` when the node follows the simulator)."""

EVERY_TOPIC: tuple[KeySpec, ...] = tuple(spec for spec in keys.REGISTRY_KEYS if spec.kind is keys.KeyKind.TOPIC)
"""Every topic of the registry: what an observer (the bridge) declares it subscribes."""


@dataclass(frozen=True)
class Interface:
    """One service's declared use of the keys."""

    name: str
    subscribes: tuple[KeySpec, ...] = ()
    watches: tuple[KeySpec, ...] = ()
    """Liveliness tokens it follows."""
    queries: tuple[KeySpec, ...] = ()
    """Queryables it calls (actions, registries)."""
    executive: bool = False
    """Stands for the executive level: publishes the keys whose publisher is ``executive``."""

    def __post_init__(self) -> None:
        for spec in self.subscribes:
            if spec.kind is not keys.KeyKind.TOPIC:
                raise ValueError(f"{self.name}: {spec.template} is a {spec.kind.value}, not a topic to subscribe")
        for spec in self.watches:
            if spec.kind is not keys.KeyKind.LIVELINESS:
                raise ValueError(f"{self.name}: {spec.template} is not a liveliness token")
        for spec in self.queries:
            if spec.kind is not keys.KeyKind.QUERYABLE:
                raise ValueError(f"{self.name}: {spec.template} is not a queryable")

    def owns(self, spec: KeySpec) -> bool:
        """Whether the service may publish (or serve, or hold) ``spec``."""
        return spec.publisher in (self.name, EVERY_SERVICE) or (self.executive and spec.publisher == keys.EXECUTIVE)

    def publishes(self) -> tuple[KeySpec, ...]:
        """The topics the service may publish, in registry order."""
        return tuple(spec for spec in keys.REGISTRY_KEYS if spec.kind is keys.KeyKind.TOPIC and self.owns(spec))

    def topics(self) -> tuple[KeySpec, ...]:
        """The service's own topics: what it publishes beyond the per-service keys every node has."""
        return tuple(spec for spec in self.publishes() if spec.publisher != EVERY_SERVICE)

    def observes(self) -> bool:
        """Reads every topic (an observer such as the bridge: ``Node.tap``)."""
        return set(EVERY_TOPIC) <= set(self.subscribes)

    def may_subscribe(self, spec: KeySpec) -> bool:
        """Whether the declaration covers a subscription to ``spec``."""
        return spec in self.subscribes or spec in NODE_SUBSCRIBES

    def uses(self, spec: KeySpec) -> bool:
        """Whether the service reads ``spec`` in any way (subscribes, watches or queries it)."""
        return spec in self.subscribes or spec in self.watches or spec in self.queries
