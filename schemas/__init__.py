"""Magellan's contract: pydantic models of every message and user file, and the key registry.

``MODELS`` lists every model with an exported JSON Schema; ``schemas.export``
writes them and guards their versions.
"""

from schemas import files, messages
from schemas.base import FRAME_BASE, FRAME_ENU, FRAME_WGS84, Header, Message, Model, Point2, Quaternion, Vector3
from schemas.files import FileError, load_file
from schemas.keys import REGISTRY_KEYS, KeySpec

MESSAGE_MODELS: tuple[type[Model], ...] = tuple(
    getattr(messages, name)
    for name in messages.__all__
    if isinstance(getattr(messages, name), type) and issubclass(getattr(messages, name), Model)
)
FILE_MODELS: tuple[type[Model], ...] = (
    files.MapGeoreference,
    files.Mission,
    files.MissionDdm,
    files.Course,
)
MODELS: tuple[type[Model], ...] = MESSAGE_MODELS + FILE_MODELS

__all__ = [
    "FILE_MODELS",
    "FRAME_BASE",
    "FRAME_ENU",
    "FRAME_WGS84",
    "MESSAGE_MODELS",
    "MODELS",
    "REGISTRY_KEYS",
    "FileError",
    "Header",
    "KeySpec",
    "Message",
    "Model",
    "Point2",
    "Quaternion",
    "Vector3",
    "load_file",
]
