"""The key table of the registry as rows, for ``magellan keys`` and docs/architecture.md."""

from __future__ import annotations

from schemas.keys import REGISTRY_KEYS, KeySpec

COLUMNS = ("key", "kind", "model", "publisher", "subscribers", "rate (Hz)")


def _model_name(spec: KeySpec) -> str:
    if spec.kind.value == "liveliness":
        return "(token, no payload)"
    parts = []
    if spec.model is not None:
        jpeg = spec.encoding.value == "image/jpeg"
        parts.append(spec.model.__name__ + (" (attachment; JPEG payload)" if jpeg else ""))
    if spec.reply_model is not None:
        parts.append(f"reply {spec.reply_model.__name__}")
    return ", ".join(parts)


def _rate(spec: KeySpec) -> str:
    if spec.rate_hz is not None:
        return f"{spec.rate_hz:g}"
    return {"topic": "on change", "queryable": "on request", "liveliness": "held"}[spec.kind.value]


def rows() -> list[tuple[str, ...]]:
    """One row per key template, in registry order."""
    return [
        (
            spec.template,
            spec.kind.value + (" (sim only)" if spec.sim_only else ""),
            _model_name(spec),
            spec.publisher,
            ", ".join(spec.subscribers),
            _rate(spec),
        )
        for spec in REGISTRY_KEYS
    ]


def markdown() -> str:
    """The key table as a Markdown table."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += [
        "| " + " | ".join(f"`{cell}`" if index == 0 else cell for index, cell in enumerate(row)) + " |"
        for row in rows()
    ]
    return "\n".join(lines) + "\n"
