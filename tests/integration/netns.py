"""Two hosts on one machine: network namespaces "robot" and "laptop" joined by a veth pair (root only).

``hosts`` is a pytest fixture: it skips, saying why, where namespaces cannot be made (not root, no
iproute2), and removes them afterwards. ``Hosts.cut`` takes the laptop's side of the link down, as a Wi-Fi
link lost (no FIN, no RST: packets stop, and only Zenoh's lease can tell); ``Hosts.restore`` brings it back.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

SUBNET = "10.213.77"
ROBOT_ADDRESS = f"{SUBNET}.1"
LAPTOP_ADDRESS = f"{SUBNET}.2"


def ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)


@dataclass(frozen=True)
class Hosts:
    """The two namespaces and the two ends of the link between them."""

    robot: str
    laptop: str
    robot_link: str
    laptop_link: str

    def cut(self) -> None:
        done = ip("-n", self.laptop, "link", "set", self.laptop_link, "down")
        assert done.returncode == 0, done.stderr

    def restore(self) -> None:
        done = ip("-n", self.laptop, "link", "set", self.laptop_link, "up")
        assert done.returncode == 0, done.stderr


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) on this machine")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root; run as root (CI does) for the two-host tests")
    tag = f"mg{os.getpid() % 100000}"
    made = Hosts(f"{tag}-robot", f"{tag}-laptop", f"{tag}a", f"{tag}b")
    added = ip("netns", "add", made.robot)
    if added.returncode != 0:
        pytest.skip(f"cannot create a network namespace here: {added.stderr.strip()}")
    try:
        steps = [
            ("netns", "add", made.laptop),
            ("link", "add", made.robot_link, "type", "veth", "peer", "name", made.laptop_link),
            ("link", "set", made.robot_link, "netns", made.robot),
            ("link", "set", made.laptop_link, "netns", made.laptop),
            ("-n", made.robot, "addr", "add", f"{ROBOT_ADDRESS}/24", "dev", made.robot_link),
            ("-n", made.laptop, "addr", "add", f"{LAPTOP_ADDRESS}/24", "dev", made.laptop_link),
            ("-n", made.robot, "link", "set", made.robot_link, "up"),
            ("-n", made.laptop, "link", "set", made.laptop_link, "up"),
            ("-n", made.robot, "link", "set", "lo", "up"),
            ("-n", made.laptop, "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = ip(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot wire the namespaces (ip {' '.join(step)}): {done.stderr.strip()}")
        yield made
    finally:
        for name in (made.robot, made.laptop):
            ip("netns", "del", name)
