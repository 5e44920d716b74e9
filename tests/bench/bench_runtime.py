"""Benchmark: one-hop latency and throughput of the runtime's typed pub/sub against bare zenoh-python.

Two processes on loopback: this one subscribes, a child publishes. For each
payload (a WheelSpeedCommand, the control loop's message, about 100 B; and a
PoseWithCovariance, about 1 KB) the same message travels both ways:

- typed: ``Node.publisher(spec).put(model)`` to ``Node.subscribe(spec, callback)``, i.e. JSON
  encode, Zenoh, JSON decode and validation, counters, callback;
- bare: ``session.put(key, bytes)`` of the pre-encoded JSON to a bare subscriber callback.

One-way latency uses CLOCK_MONOTONIC, which Linux shares between processes.
Run: ``make bench`` or ``.venv/bin/python tests/bench/bench_runtime.py [--messages N]``.
Target (issue 2): typed p50 at most 1.2 times bare p50.
"""

from __future__ import annotations

import argparse
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

from schemas import keys  # noqa: E402
from schemas.base import Header, Message, Quaternion, Vector3  # noqa: E402
from schemas.keys import KeySpec  # noqa: E402
from schemas.messages import PoseWithCovariance, WheelSpeedCommand  # noqa: E402
from services.common.codec import encode  # noqa: E402
from services.common.node import Node  # noqa: E402
from services.common.session import open_session  # noqa: E402
from services.common.settings import CommonSettings, load_settings  # noqa: E402

STAMP = struct.Struct("<q")


def sample_pose(stamp_ns: int) -> PoseWithCovariance:
    """The benchmark message: a full pose with its 9x9 covariance."""
    return PoseWithCovariance(
        header=Header(stamp_ns=stamp_ns),
        position_m=Vector3(x=12.345678, y=-98.765432, z=0.5),
        orientation=Quaternion.from_yaw(0.7),
        velocity_mps=Vector3(x=0.9, y=0.05),
        pose_covariance=[0.04 * (i % 7 == 0) + 1.234567e-5 * i for i in range(36)],
        velocity_covariance_m2ps2=[0.01 * (i % 4 == 0) + 2.5e-6 * i for i in range(9)],
    )


def sample_command(stamp_ns: int) -> WheelSpeedCommand:
    """The small benchmark message: wheel-speed setpoints."""
    return WheelSpeedCommand(header=Header(stamp_ns=stamp_ns), left_rps=3.14159, right_rps=-2.71828)


PAYLOADS: dict[str, tuple[KeySpec, Callable[[int], Message]]] = {
    "wheel_speeds": (keys.WHEEL_SPEEDS, sample_command),
    "pose": (keys.POSE, sample_pose),
}


def sender(payload: str, mode: str, endpoint: str, messages: int, rate_hz: float) -> None:
    """Child process: publish ``messages`` messages, paced at ``rate_hz`` (0: as fast as possible)."""
    settings = load_settings(CommonSettings, environ={}, overrides={"zenoh": {"connect": [endpoint]}})
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    spec, make = PAYLOADS[payload]
    key = spec.key(robot=settings.robot)
    with Node("bench_sender", settings) as node:
        publisher = node.publisher(spec)
        bare = node.session.declare_publisher(
            key, encoding=zenoh.Encoding.APPLICATION_JSON, congestion_control=zenoh.CongestionControl.DROP
        )
        template = encode(make(0))
        pose = make(0)
        time.sleep(1.0)  # let the subscriber's declaration arrive
        next_send = time.monotonic()
        for _ in range(messages):
            if period:
                next_send += period
                while time.monotonic() < next_send:
                    pass
            now = time.monotonic_ns()
            if mode == "typed":
                pose.header.stamp_ns = now  # the application built its message already
                publisher.put(pose)
            else:
                bare.put(STAMP.pack(now) + template)
        time.sleep(0.5)
        bare.undeclare()


@dataclass
class Result:
    """Figures of one run."""

    payload: str
    mode: str
    sent: int
    received: int
    p50_us: float
    p99_us: float
    throughput_per_s: float
    flat_received: int


def measure(payload: str, mode: str, *, messages: int, rate_hz: float) -> tuple[list[int], int, float]:
    """Start a sender child and collect one-way latencies (ns); also the receive span in s."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    latencies: list[int] = []
    times: list[int] = []
    lock = threading.Lock()
    settings = load_settings(CommonSettings, environ={}, overrides={"zenoh": {"listen": [endpoint], "connect": []}})
    session = open_session(settings.zenoh)
    node = Node("bench_receiver", settings, session=session)
    spec = PAYLOADS[payload][0]
    if mode == "typed":

        def on_pose(message: Message) -> None:
            now = time.monotonic_ns()
            with lock:
                latencies.append(now - message.header.stamp_ns)
                times.append(now)

        node.subscribe(spec, on_pose)
    else:

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.monotonic_ns()
            (stamp,) = STAMP.unpack_from(sample.payload.to_bytes())
            with lock:
                latencies.append(now - stamp)
                times.append(now)

        subscriber = session.declare_subscriber(spec.key(robot=settings.robot), on_sample)
    child = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--payload",
            payload,
            "--sender",
            mode,
            "--endpoint",
            endpoint,
            "--messages",
            str(messages),
            "--rate",
            str(rate_hz),
        ],
        cwd=ROOT,
    )
    try:
        child.wait(timeout=120)
    finally:
        if child.poll() is None:
            child.kill()
    if mode != "typed":
        subscriber.undeclare()
    node.close()
    session.close()
    span_s = (times[-1] - times[0]) / 1e9 if len(times) > 1 else float("nan")
    return latencies, len(latencies), span_s


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def percentile(values: list[int], q: float) -> float:
    """The q-quantile (0..1) in microseconds."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] / 1000.0


def run(payload: str, messages: int, rate_hz: float, rounds: int) -> tuple[Result, Result]:
    """Latency at ``rate_hz`` and throughput flat out, bare and typed alternating, ``rounds`` times."""
    latencies: dict[str, list[int]] = {"bare": [], "typed": []}
    received = {"bare": 0, "typed": 0}
    for round_index in range(rounds):
        for mode in ("bare", "typed"):
            print(
                f"  {payload} {mode}: latency round {round_index + 1}/{rounds} ({messages} at {rate_hz:g} Hz)",
                file=sys.stderr,
                flush=True,
            )
            values, count, _span = measure(payload, mode, messages=messages, rate_hz=rate_hz)
            latencies[mode] += values
            received[mode] += count
    results = []
    for mode in ("bare", "typed"):
        print(f"  {payload} {mode}: throughput ({messages} flat out)", file=sys.stderr, flush=True)
        _, flat_received, span = measure(payload, mode, messages=messages, rate_hz=0)
        results.append(
            Result(
                payload,
                mode,
                messages * rounds,
                received[mode],
                percentile(latencies[mode], 0.5),
                percentile(latencies[mode], 0.99),
                flat_received / span if span > 0 else float("nan"),
                flat_received,
            )
        )
    return results[0], results[1]


def table(pairs: list[tuple[Result, Result]]) -> str:
    """The figures as a text table, with the typed/bare ratios per payload."""
    header = (
        f"{'payload':13s} {'path':6s} {'bytes':>6s} {'sent':>6s} {'recv':>6s} {'p50 us':>8s} {'p99 us':>8s} "
        f"{'msg/s':>8s} {'flat recv':>9s} {'p50 ratio':>10s}"
    )
    lines = [header, "-" * len(header)]
    for bare, typed in pairs:
        size = len(encode(PAYLOADS[bare.payload][1](0)))
        ratio = typed.p50_us / bare.p50_us
        for r in (bare, typed):
            cell = f"{ratio:10.3f}" if r is typed else f"{'':10s}"
            lines.append(
                f"{r.payload:13s} {r.mode:6s} {size:6d} {r.sent:6d} {r.received:6d} {r.p50_us:8.1f} "
                f"{r.p99_us:8.1f} {r.throughput_per_s:8.0f} {r.flat_received:9d} {cell}"
            )
    lines.append(
        "(latency: one-way, paced; msg/s: receive rate with the sender flat out, DROP congestion control; "
        "flat recv: of the messages sent flat out, how many arrived)"
    )
    lines.append("")
    for bare, typed in pairs:
        ratio = typed.p50_us / bare.p50_us
        verdict = "met" if ratio <= 1.2 else "NOT met"
        lines.append(
            f"{bare.payload}: typed adds {typed.p50_us - bare.p50_us:.1f} us at p50, ratio {ratio:.3f} "
            f"(target <= 1.20: {verdict}); throughput ratio {typed.throughput_per_s / bare.throughput_per_s:.3f}"
        )
    return "\n".join(lines)


def main() -> None:
    """Parse flags; run as the benchmark, or as its sender child."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=3000)
    parser.add_argument("--rate", type=float, default=500.0, help="latency runs' send rate, Hz")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--payload", choices=sorted(PAYLOADS), action="append", help="default: all")
    parser.add_argument("--sender", choices=["typed", "bare"], help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = parser.parse_args()
    payloads = args.payload or list(PAYLOADS)
    if args.sender:
        sender(payloads[0], args.sender, args.endpoint, args.messages, args.rate)
        return
    print(
        f"bench_runtime: {args.messages} messages x {args.rounds} rounds per path and payload, "
        f"latency at {args.rate:g} Hz, loopback, two processes",
        flush=True,
    )
    pairs = [run(payload, args.messages, args.rate, args.rounds) for payload in payloads]
    print(table(pairs))


if __name__ == "__main__":
    main()
