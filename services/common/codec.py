"""Encoding and decoding of schema models on the wire, and the counters a service reports.

Payloads are the model's JSON (``application/json``). A payload that does
not decode into its key's model raises ``DecodeError`` with a sentence fit
for a log line; the node counts it and carries on.
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import TypeVar

from pydantic import ValidationError

from schemas.base import Model

M = TypeVar("M", bound=Model)

MAX_PAYLOAD_BYTES = 8 * 1024 * 1024
"""Largest payload any subscriber accepts (a camera frame is well under this)."""


class DecodeError(ValueError):
    """A payload was refused: not JSON, wrong shape, or out of range."""


def encode(message: Model) -> bytes:
    """The wire form of a model: compact JSON bytes, straight from pydantic-core's serializer."""
    return message.__pydantic_serializer__.to_json(message)


def decode(payload: bytes, model: type[M]) -> M:
    """Validate ``payload`` as ``model`` (pydantic-core parses and validates the bytes in one pass);
    ``DecodeError`` says why not."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        message: M = model.__pydantic_validator__.validate_json(payload)
        return message
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "(payload)"
        more = f" (+{error.error_count() - 1} more)" if error.error_count() > 1 else ""
        raise DecodeError(f"not a valid {model.__name__}: {where}: {first['msg']}{more}") from None


class Counters:
    """Thread-safe named counters (messages in, out, refused, errors)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()

    def add(self, name: str, amount: int = 1) -> None:
        """Increase ``name`` by ``amount``."""
        with self._lock:
            self._counts[name] += amount

    def get(self, name: str) -> int:
        """Current value of ``name`` (0 if never counted)."""
        with self._lock:
            return self._counts[name]

    def set(self, name: str, value: int) -> None:
        """Set ``name`` (a count kept elsewhere, mirrored into health)."""
        with self._lock:
            self._counts[name] = value

    def snapshot(self) -> dict[str, int]:
        """A copy of every counter."""
        with self._lock:
            return dict(self._counts)
