"""Export every model's JSON Schema, and keep each schema version's fingerprint.

``schemas/json/<Model>.json`` is the committed schema; ``schemas/json/versions.json``
records, for each model, the SHA-256 of its schema at every version ever
exported. Exporting a changed schema under an already recorded version is
refused: bump the model's ``schema_version`` first. The contract tests run the
same check, so CI fails on a silent change.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from schemas import MODELS
from schemas.base import Model

SCHEMA_DIR = Path(__file__).parent / "json"
VERSIONS_FILE = "versions.json"
SCHEMA_ID_PREFIX = "https://magellan.dev/schemas/"


def schema_of(model: type[Model]) -> dict[str, object]:
    """The JSON Schema of ``model``, with its id and version."""
    schema = model.model_json_schema(mode="validation")
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"{SCHEMA_ID_PREFIX}{model.__name__}/v{model.schema_version}",
        "x-schema-version": model.schema_version,
        **schema,
    }


def render(schema: dict[str, object]) -> str:
    """Canonical text of a schema: sorted keys, two-space indent, trailing newline."""
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


def fingerprint(model: type[Model]) -> str:
    """SHA-256 of the model's canonical schema."""
    return hashlib.sha256(render(schema_of(model)).encode()).hexdigest()


@dataclass(frozen=True)
class VersionProblem:
    """A model whose schema changed without a version bump."""

    model: str
    version: int
    recorded: str
    current: str

    def __str__(self) -> str:
        return (
            f"{self.model}: schema changed but schema_version is still {self.version}; "
            f"bump {self.model}.schema_version and run `magellan schemas export`"
        )


def load_versions(directory: Path) -> dict[str, dict[str, str]]:
    """The recorded fingerprints, ``{model: {version: sha256}}``."""
    path = directory / VERSIONS_FILE
    if not path.exists():
        return {}
    data: dict[str, dict[str, str]] = json.loads(path.read_text())
    return data


def version_problems(
    versions: dict[str, dict[str, str]], *, models: tuple[type[Model], ...] = MODELS
) -> list[VersionProblem]:
    """Models whose current schema differs from the fingerprint recorded for their version."""
    problems = []
    for model in models:
        recorded = versions.get(model.__name__, {}).get(str(model.schema_version))
        current = fingerprint(model)
        if recorded is not None and recorded != current:
            problems.append(VersionProblem(model.__name__, model.schema_version, recorded, current))
    return problems


def export(directory: Path = SCHEMA_DIR) -> list[Path]:
    """Write one JSON Schema per model and update the fingerprints; refuse an unbumped change."""
    directory.mkdir(parents=True, exist_ok=True)
    versions = load_versions(directory)
    problems = version_problems(versions)
    if problems:
        raise ValueError("\n".join(str(problem) for problem in problems))
    written = []
    for model in MODELS:
        path = directory / f"{model.__name__}.json"
        path.write_text(render(schema_of(model)))
        versions.setdefault(model.__name__, {})[str(model.schema_version)] = fingerprint(model)
        written.append(path)
    (directory / VERSIONS_FILE).write_text(json.dumps(versions, indent=2, sort_keys=True) + "\n")
    return written
