"""Entry point shared by every service: flags, settings, logging, node, run.

``python -m services.<name>`` and ``magellan run <name>`` both end here.
The flags follow the zenoh-python examples (``--mode``, ``--connect``,
``--listen``, ``--config``) plus ``--settings FILE`` and ``--set key=value``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cv2
import zenoh

from schemas.files import FileError
from services.common.clock import SimClock
from services.common.errors import StartupError
from services.common.interface import Interface
from services.common.node import Node
from services.common.settings import CommonSettings, SettingsError, load_settings, merge, parse_assignment

S = TypeVar("S", bound=CommonSettings)
log = logging.getLogger(__name__)

OPENCV_THREADS = 1
"""OpenCV's worker threads per service: the stack's processes share the robot's cores, and one image per call
is too little work to split (on 2 cores, a JPEG encode takes 0.46 ms on one thread, 0.70 ms on two)."""


def share_the_cores() -> None:
    """Run OpenCV on the calling thread (``OPENCV_THREADS``), as every service does."""
    cv2.setNumThreads(OPENCV_THREADS)


def add_common_flags(parser: argparse.ArgumentParser) -> None:
    """Add the flags every Magellan process understands."""
    parser.add_argument("--settings", type=Path, help="TOML settings file (or $MAGELLAN_SETTINGS)")
    parser.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting, e.g. --set zenoh.mode=client (repeatable)",
    )
    parser.add_argument("--robot", help="robot name in every key (default bruce)")
    parser.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode")
    parser.add_argument("--connect", "-e", action="append", metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    parser.add_argument("--listen", "-l", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    parser.add_argument("--config", type=Path, help="Zenoh json5 config file")
    parser.add_argument("--clock", choices=["wall", "sim"], help="follow the wall clock or sim/clock")
    parser.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def overrides_from(args: argparse.Namespace) -> dict[str, Any]:
    """The settings overrides that the parsed common flags ask for."""
    values: dict[str, Any] = {}
    for text in args.assignments:
        values = merge(values, parse_assignment(text))
    zenoh_values = {
        name: value
        for name, value in (
            ("mode", args.mode),
            ("connect", args.connect),
            ("listen", args.listen),
            ("config_file", args.config),
        )
        if value is not None
    }
    if zenoh_values:
        values = merge(values, {"zenoh": zenoh_values})
    if args.robot:
        values["robot"] = args.robot
    if args.clock:
        values = merge(values, {"clock": {"source": args.clock}})
    if args.log_level:
        values = merge(values, {"log": {"level": args.log_level}})
    return values


def configure_logging(name: str, level: str) -> None:
    """One line per record, prefixed by the service name."""
    logging.basicConfig(
        level=level,
        format=f"%(asctime)s %(levelname)-7s {name}: %(message)s",
        stream=sys.stderr,
        force=True,
    )


@dataclass(frozen=True)
class Flag:
    """A service's own flag: a shortcut for ``--set <path>=<value>``."""

    path: str
    type: Callable[[str], Any]
    help: str


def service_main(
    name: str,
    settings_cls: type[S],
    build: Callable[[Node, S], None],
    argv: Sequence[str] | None = None,
    *,
    description: str = "",
    flags: dict[str, Flag] | None = None,
    interface: Interface,
) -> int:
    """Parse flags, load settings, open the node, let ``build`` declare the service, run it.

    The node holds the service to ``interface`` (its package's ``INTERFACE``): a subscription or a
    publisher it does not declare is refused at start.

    ``build`` refuses to start by raising ``FileError`` or ``StartupError``. Exit codes: 0
    after a clean stop, 2 for bad settings or input files, 3 if Zenoh cannot open.
    """
    parser = argparse.ArgumentParser(prog=f"magellan run {name}", description=description)
    add_common_flags(parser)
    own = flags or {}
    for flag, spec in own.items():
        parser.add_argument(flag, dest=f"own_{flag.lstrip('-').replace('-', '_')}", type=spec.type, help=spec.help)
    args = parser.parse_args(argv)
    overrides = overrides_from(args)
    for flag, spec in own.items():
        value = getattr(args, f"own_{flag.lstrip('-').replace('-', '_')}")
        if value is not None:
            overrides = merge(overrides, _nested(spec.path, value))
    try:
        settings = load_settings(settings_cls, service=name, file=args.settings, overrides=overrides)
    except SettingsError as error:
        print(f"{name}: {error}", file=sys.stderr)
        return 2
    configure_logging(name, settings.log.level)
    share_the_cores()
    zenoh.init_log_from_env_or("error")
    try:
        node = Node(name, settings, interface=interface)
    except zenoh.ZError as error:
        log.error("cannot open the Zenoh session: %s", error)
        return 3
    with node:
        try:
            build(node, settings)
        except (FileError, StartupError) as error:
            log.error("refusing to start: %s", error)
            return 2
        if isinstance(node.clock, SimClock):
            log.info("following sim/clock")
        return node.run()


def _nested(path: str, value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    cursor = out
    parts = path.split(".")
    for part in parts[:-1]:
        cursor = cursor.setdefault(part, {})
    cursor[parts[-1]] = value
    return out
