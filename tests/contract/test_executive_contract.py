"""The executive level's contract: the gateway publishes the same keys, schemas and rates as the simulator.

Both run as real processes on a real Zenoh session; the gateway talks to the
emulated robot (``services.simulator.emulator``: boards and GPS on real ptys,
the camera as an MJPEG stream), the simulator runs in real time.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import pytest

from schemas import keys
from services.common.codec import decode
from services.simulator.settings import COURSES
from tests.integration.harness import Hub, wait_for

COURSE = str(COURSES / "open_field.toml")
WINDOW_S = 4.0
SENSORS = (keys.GPS, keys.IMU, keys.WHEELS, keys.SONAR, keys.BUMPER, keys.BUTTONS, keys.CAMERA)


def sample_sensors(hub: Hub) -> tuple[dict[str, float], dict[str, bytes]]:
    """Rates (Hz) and the last payload of every sensor key over ``WINDOW_S`` once the camera runs."""
    with hub.collect(f"{keys.ROOT}/{hub.robot}/sensors/**") as seen:
        wait_for(lambda: any(k.endswith("/camera") for k, _ in seen), timeout_s=30, what="a camera frame")
        seen.clear()
        time.sleep(WINDOW_S)
        samples = list(seen)
    counts = Counter(key for key, _ in samples)
    return {key: n / WINDOW_S for key, n in counts.items()}, dict(samples)


@pytest.mark.timeout(120)
def test_the_gateway_looks_exactly_like_the_simulator(tmp_path: Path) -> None:
    results = {}
    (tmp_path / "sim").mkdir()
    (tmp_path / "gw").mkdir()
    hub = Hub(tmp_path / "sim")
    try:
        simulator = hub.start("services.simulator", "--course", COURSE, "--speed", "1")
        hub.wait_alive("simulator", timeout_s=30)
        results["simulator"] = sample_sensors(hub)
        simulator.stop()
    finally:
        hub.close()
    hub = Hub(tmp_path / "gw")
    try:
        devices = tmp_path / "devices"
        hub.start("services.simulator.emulator", "--course", COURSE, "--devices", str(devices), "--camera-port", "0",
                  name="emulator")  # fmt: skip
        wait_for((devices / "gps").is_symlink, timeout_s=30, what="the emulated devices")
        url_line = wait_for(lambda: [ln for ln in hub.services[0].log().splitlines() if "camera http://" in ln],
                            timeout_s=30, what="the camera URL")  # fmt: skip
        url = url_line[0].split("camera ", 1)[1].strip()
        hub.start("services.gateway", "--motor-port", str(devices / "motor"), "--sensor-port", str(devices / "sensor"),
                  "--gps-port", str(devices / "gps"), "--camera", url)  # fmt: skip
        hub.wait_alive("gateway", timeout_s=30)
        results["gateway"] = sample_sensors(hub)
    finally:
        hub.close()
    sim_rates, sim_last = results["simulator"]
    gw_rates, gw_last = results["gateway"]
    print(f"{'key':<28s} {'simulator Hz':>12s} {'gateway Hz':>11s}")
    for key in sorted(sim_rates):
        print(f"{key.split('/', 2)[-1]:<28s} {sim_rates[key]:12.1f} {gw_rates.get(key, 0.0):11.1f}")
    expected = {spec.key(robot=hub.robot) for spec in SENSORS}
    assert set(sim_rates) == set(gw_rates) == expected
    for key, rate in sim_rates.items():
        assert gw_rates[key] == pytest.approx(rate, rel=0.15), key
    for spec in SENSORS:
        key = spec.key(robot=hub.robot)
        if spec is keys.CAMERA:
            assert sim_last[key][:2] == gw_last[key][:2] == b"\xff\xd8"  # both JPEG
            continue
        simulated, real = decode(sim_last[key], spec.model), decode(gw_last[key], spec.model)
        assert type(simulated) is type(real)
        assert simulated.header.frame_id == real.header.frame_id, key  # type: ignore[attr-defined]
