"""Which services of the stack are present in this checkout, and how to start one."""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from pathlib import Path

from schemas.keys import SERVICES


def available() -> list[str]:
    """Services of ``schemas.keys.SERVICES`` that have a runnable package here."""
    here = Path(__file__).parent
    return [name for name in SERVICES if (here / name / "node.py").is_file()]


def run(name: str, argv: Sequence[str]) -> int:
    """Run service ``name`` in this process with command-line ``argv``; its exit code."""
    if name not in SERVICES:
        raise KeyError(f"unknown service {name!r}; the stack has {', '.join(SERVICES)}")
    if name not in available():
        raise KeyError(f"service {name!r} is not built yet in this checkout")
    module = importlib.import_module(f"services.{name}.node")
    code: int = module.main(list(argv))
    return code
