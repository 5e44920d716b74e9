"""Unwanted peers: the secure router lets only the robot's services drive, the operator watch, raise and ask.

A real router (``magellan router --config`` with deploy/zenoh/robot-router-secure.json5, its paths and ports
moved into the test's directory) and real client sessions built from the profile files; the certificates come
from deploy/zenoh/make-certs.sh.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from schemas import keys
from services.launch.launcher import free_port
from tests.integration.harness import ROOT, interrupt, wait_for, wait_listening

ZENOH = ROOT / "deploy" / "zenoh"
MAGELLAN = Path(sys.executable).with_name("magellan")
PUTS = 1000
PASSWORDS = {"robot": "robot-secret", "operator": "operator-secret", "viewer": "viewer-secret"}


@dataclass
class Secure:
    dir: Path
    tcp: str
    tls: str

    def profile(self, name: str, **passwords: str) -> Path:
        """A profile file with its paths moved here, its endpoint on this test's ports, its password set."""
        text = (ZENOH / f"{name}.json5").read_text().replace("/etc/magellan/zenoh/certs", str(self.dir / "certs"))
        text = text.replace("/etc/magellan/zenoh", str(self.dir))
        text = text.replace("tcp/127.0.0.1:7447", self.tcp).replace("tcp/0.0.0.0:7447", self.tcp)
        text = text.replace("tls/0.0.0.0:7448", self.tls).replace("tls/192.168.4.1:7448", self.tls)
        for placeholder, value in passwords.items():
            text = text.replace(placeholder, value)
        path = self.dir / f"{name}.json5"
        path.write_text(text)
        return path

    def session(self, name: str, **overrides: object) -> zenoh.Session:
        config = zenoh.Config.from_file(str(self.profile(name, **{
            "CHANGE-ME-robot": PASSWORDS["robot"], "CHANGE-ME-operator": PASSWORDS["operator"]})))  # fmt: skip
        for path, value in overrides.items():
            config.insert_json5(path, json.dumps(value))
        return zenoh.open(config)


@pytest.fixture
def secure(tmp_path: Path) -> Iterator[Secure]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: the certificates cannot be made")
    made = subprocess.run(["bash", str(ZENOH / "make-certs.sh"), str(tmp_path / "certs"), "192.168.4.1", "operator"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert made.returncode == 0, made.stderr
    (tmp_path / "credentials.txt").write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    tcp_port, tls_port = free_port(), free_port()
    secure = Secure(tmp_path, f"tcp/127.0.0.1:{tcp_port}", f"tls/127.0.0.1:{tls_port}")
    log = tmp_path / "router.log"
    with log.open("wb") as out:
        router = subprocess.Popen([str(MAGELLAN), "router", "--config", str(secure.profile("robot-router-secure"))],
                                  stdout=out, stderr=subprocess.STDOUT)  # fmt: skip

    try:
        wait_listening(tcp_port, what="the secure router")
        assert router.poll() is None, log.read_text()
        yield secure
    finally:
        interrupt(router)


class Counter:
    def __init__(self) -> None:
        self.n = 0
        self.lock = threading.Lock()

    def __call__(self, _sample: zenoh.Sample) -> None:
        with self.lock:
            self.n += 1


@pytest.mark.timeout(90)
def test_only_the_robots_services_reach_the_actuators_and_the_operator_raises_and_asks(secure: Secure) -> None:
    robot = secure.session("robot-service-secure")
    robot_publisher = secure.session("robot-service-secure")
    operator = secure.session("laptop-operator")
    as_viewer = {"transport/auth/usrpwd/user": "viewer", "transport/auth/usrpwd/password": PASSWORDS["viewer"]}
    viewer = secure.session("robot-service-secure", **as_viewer)
    sessions = [robot, robot_publisher, operator, viewer]
    try:
        wheels, estop, conditions, sensors = Counter(), Counter(), Counter(), Counter()
        subscribers = [
            robot.declare_subscriber(keys.WHEEL_SPEEDS.key(), wheels),
            robot.declare_subscriber(keys.ESTOP.key(), estop),
            robot.declare_subscriber(keys.CONDITION.pattern(robot="bruce"), conditions),
            operator.declare_subscriber(f"{keys.ROOT}/bruce/sensors/**", sensors),
        ]
        queryable = robot.declare_queryable(keys.ACTION.key(robot="bruce", service="orchestrator", name="safe_stop"),
                                            lambda query: query.reply(query.key_expr, b'{"ok": true}'))  # fmt: skip
        time.sleep(1.0)
        block = zenoh.CongestionControl.BLOCK
        results = []
        for who, session in (("operator (mTLS + password)", operator), ("viewer (password)", viewer),
                             ("robot service", robot_publisher)):  # fmt: skip
            before = (wheels.n, estop.n)
            for _ in range(PUTS):
                session.put(keys.WHEEL_SPEEDS.key(), b"{}", congestion_control=block)
                session.put(keys.ESTOP.key(), b"{}", congestion_control=block)
            time.sleep(1.5)
            results.append((who, wheels.n - before[0], estop.n - before[1]))
        print(f"{'sender':<28s} {'wheel_speeds delivered':>24s} {'estop delivered':>16s}")
        for who, w, e in results:
            print(f"{who:<28s} {w:>18d}/{PUTS} {e:>10d}/{PUTS}")
        assert results[0][1:] == (0, 0) and results[1][1:] == (0, 0)
        assert results[2][1:] == (PUTS, PUTS)
        # the operator raises a condition and requests an action; the viewer can do neither
        operator.put(keys.CONDITION.key(robot="bruce", service="operator", name="go"), b"{}")
        viewer.put(keys.CONDITION.key(robot="bruce", service="viewer", name="go"), b"{}")
        wait_for(lambda: conditions.n >= 1, timeout_s=5, what="the operator's condition")
        time.sleep(0.5)
        assert conditions.n == 1
        action = keys.ACTION.key(robot="bruce", service="orchestrator", name="safe_stop")
        replies = [r for r in operator.get(action, timeout=3) if r.ok is not None]
        assert [r.ok.payload.to_bytes() for r in replies] == [b'{"ok": true}']
        assert [r for r in viewer.get(action, timeout=1) if r.ok is not None] == []
        robot_publisher.put(keys.IMU.key(), b"{}")
        wait_for(lambda: sensors.n >= 1, timeout_s=5, what="the operator watching the sensors")
        queryable.undeclare()
        for subscriber in subscribers:
            subscriber.undeclare()
    finally:
        for session in sessions:
            session.close()


@pytest.mark.timeout(60)
def test_the_router_refuses_a_wrong_password_and_a_tls_client_without_a_certificate(secure: Secure) -> None:
    with pytest.raises(zenoh.ZError):
        secure.session("robot-service-secure", **{"transport/auth/usrpwd/password": "guess"})
    with pytest.raises(zenoh.ZError):
        secure.session("laptop-operator", **{"transport/link/tls/connect_certificate": None,
                                             "transport/link/tls/connect_private_key": None})  # fmt: skip
    with pytest.raises(zenoh.ZError):  # no credentials at all
        secure.session("robot-service-secure", **{"transport/auth/usrpwd/user": None,
                                                  "transport/auth/usrpwd/password": None})  # fmt: skip


def _bridge(secure: Secure, login: str, port: int) -> subprocess.Popen[bytes]:
    """A bridge process logged in to the secure router as ``login`` (operator or viewer)."""
    text = secure.profile("robot-bridge-secure", **{"CHANGE-ME-operator": PASSWORDS["operator"]}).read_text()
    if login != "operator":
        text = text.replace('user: "operator"', f'user: "{login}"').replace(PASSWORDS["operator"], PASSWORDS[login])
    config = secure.dir / f"bridge-{login}.json5"
    config.write_text(text)
    command = [sys.executable, "-m", "services.bridge", "--config", str(config), "--port", str(port),
               "--set", "bridge.action_timeout_s=3"]  # fmt: skip
    with (secure.dir / f"bridge-{login}.log").open("wb") as log:
        return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)


@pytest.mark.timeout(120)
def test_the_bridge_has_its_logins_rights_a_viewers_estop_is_refused_an_operators_goes_through(secure: Secure) -> None:
    from tests.integration.foxglove_client import FoxgloveClient  # noqa: PLC0415

    robot = secure.session("robot-service-secure")
    calls: list[str] = []
    action = keys.ACTION.key(robot="bruce", service="orchestrator", name="safe_stop")

    def answer(query: zenoh.Query) -> None:
        calls.append(str(query.key_expr))
        reply = {"service": "orchestrator", "action": "safe_stop", "ok": True, "result": {"state": "safe_stop"}}
        query.reply(query.key_expr, json.dumps(reply).encode())

    queryable = robot.declare_queryable(action, answer)
    ports = {"viewer": free_port(), "operator": free_port()}
    bridges = {login: _bridge(secure, login, port) for login, port in ports.items()}
    clients: list[FoxgloveClient] = []
    try:
        for port in ports.values():
            wait_listening(port, what="a bridge's WebSocket")
        outcome = {}
        for login, port in ports.items():
            client = FoxgloveClient(f"ws://127.0.0.1:{port}")
            clients.append(client)
            client.wait_for(lambda c=client: "estop" in c.services, 10, "the bridge's services")
            before = len(calls)
            outcome[login] = (*client.answer(client.call("estop"), timeout_s=15), len(calls) - before)
        print(f"{'bridge login':<14s} {'e-stop answered':>16s} {'reached the orchestrator':>26s}")
        for login, (ok, _message, reached) in outcome.items():
            print(f"{login:<14s} {ok!s:>16s} {reached:>26d}")
        ok, message, reached = outcome["viewer"]
        assert not ok and reached == 0 and "may not request actions" in message, message
        ok, message, reached = outcome["operator"]
        assert ok and message == {"state": "safe_stop"} and reached == 1, message
    finally:
        for client in clients:
            client.close()
        for process in bridges.values():
            interrupt(process)
        queryable.undeclare()
        robot.close()
