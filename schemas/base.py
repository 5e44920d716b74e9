"""Building blocks shared by every Magellan message and file model.

Every model is strict about shape: unknown fields are refused, floats must be
finite, and arrays have a maximum length, so a malformed payload fails loudly
at the boundary instead of travelling into a filter or a controller.

Each model carries ``schema_version`` (a class variable, not a field). Change
what a model accepts and you must bump it; ``tests/contract`` holds the
fingerprint of every version ever exported and fails otherwise.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

UNIT_NORM_TOLERANCE = 1e-3
"""A quaternion whose norm is this far from 1 is refused (JSON rounding stays well inside)."""

FRAME_ENU = "enu"
"""Local ENU tangent plane at the course origin (REP 103: x east, y north, z up)."""
FRAME_BASE = "base_link"
"""Robot body frame (REP 103: x forward, y left, z up)."""
FRAME_WGS84 = "wgs84"
"""Geodetic latitude, longitude, ellipsoidal height."""

MAX_NAME_LEN = 64
NAME_PATTERN = r"^[a-z][a-z0-9_]*$"
"""Names that appear in key expressions: lower snake case, no wildcard characters."""

Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME_LEN, pattern=NAME_PATTERN)]
NonNegative = Annotated[float, Field(ge=0.0)]
Probability = Annotated[float, Field(ge=0.0, le=1.0)]


class Model(BaseModel):
    """Base of every schema model: forbids extra fields and non-finite floats."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        str_max_length=4096,
    )
    schema_version: ClassVar[int] = 1


class Header(Model):
    """Stamp, frame and sequence number carried by every message."""

    stamp_ns: int = Field(ge=0, description="Time of the data, ns, from the publishing service's clock.")
    frame_id: str = Field(default=FRAME_ENU, min_length=1, max_length=MAX_NAME_LEN)
    seq: int = Field(default=0, ge=0, description="Per-publisher sequence number, starting at 0.")


class Message(Model):
    """A message published on a key: it always has a header."""

    header: Header


class Vector3(Model):
    """A 3-vector; its unit is given by the field that holds it."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0

    def as_list(self) -> list[float]:
        """Return ``[x, y, z]``."""
        return [self.x, self.y, self.z]


class Point2(Model):
    """A point of the ENU plane, metres."""

    x_m: float
    y_m: float


class Quaternion(Model):
    """Unit quaternion (w, x, y, z), Hamilton convention, rotating body to ENU."""

    w: float = 1.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0

    @model_validator(mode="after")
    def _unit(self) -> Self:
        norm = math.sqrt(self.w**2 + self.x**2 + self.y**2 + self.z**2)
        if abs(norm - 1.0) > UNIT_NORM_TOLERANCE:
            raise ValueError(f"quaternion must have unit norm, got {norm:.6f}")
        return self

    @classmethod
    def from_yaw(cls, yaw_rad: float) -> Quaternion:
        """Rotation about z by ``yaw_rad`` (counter-clockwise from east)."""
        return cls(w=math.cos(yaw_rad / 2), x=0.0, y=0.0, z=math.sin(yaw_rad / 2))


def square_matrix(size: int, description: str) -> Any:
    """A row-major ``size`` x ``size`` float matrix field of exactly that many entries."""
    return Field(
        default_factory=lambda: [0.0] * (size * size),
        min_length=size * size,
        max_length=size * size,
        description=description,
    )
