"""Settings of the gateway service (table ``[gateway]`` of the settings file).

The defaults describe the paper's robot as the simulator models it (the same
wheel, encoder, sonar and camera figures), so a stack tuned in simulation
runs on the robot with only the device paths changed.
"""

from __future__ import annotations

import math

from pydantic import Field

from services.common.settings import CommonSettings, Section

SONAR_ANGLES_RAD = tuple(math.radians(a) for a in (-60, -40, -20, 0, 20, 40, 60, 90, 90, -90, -90))
"""Bearings of the 11 rangers in the order the sensor board reports them: the front arc, then left and right."""


class SerialPorts(Section):
    """Device paths (udev symlinks on the Pi, see deploy/) and speeds."""

    motor: str = Field(default="/dev/magellan-motor", description="Motor board: motors, encoders, contact bar.")
    sensor: str = Field(default="/dev/magellan-sensor", description="Sensor board: sonars, IMU, buttons, light.")
    gps: str = Field(default="/dev/magellan-gps", description="GNSS receiver speaking NMEA 0183.")
    baud: int = Field(default=115_200, ge=1200, le=4_000_000, description="Both microcontroller links.")
    gps_baud: int = Field(default=9600, ge=1200, le=921_600)
    heartbeat_period_s: float = Field(default=0.1, gt=0.0, le=1.0, description="Host heartbeat to the boards.")
    timeout_s: float = Field(default=0.5, gt=0.0, le=10.0, description="A board silent this long is reconnected.")
    reconnect_period_s: float = Field(default=0.5, gt=0.0, le=30.0, description="Retry period of a lost device.")


class Drive(Section):
    """The drive train and its speed loop (the executive level of Section 5.3)."""

    encoder_ticks_per_rev: int = Field(default=2048, ge=16, le=1_000_000, description="Counts per wheel turn.")
    watchdog_timeout_s: float = Field(default=0.3, gt=0.01, le=5.0, description="Stale setpoints stop the motors.")
    max_voltage_v: float = Field(default=12.0, gt=0.0, le=48.0, description="Motor supply; the MRAC saturates here.")
    nominal_h: float = Field(default=12.0, gt=0.0, description="Nominal Eq. 14 gain the MRAC starts from.")
    nominal_a: float = Field(default=4.0, gt=0.0, description="Nominal Eq. 14 pole, 1/s.")
    gamma: float = Field(default=0.02, gt=0.0, le=10.0, description="MRAC adaptation gain (Eq. 25).")


class SonarParams(Section):
    """The ultrasonic rangers."""

    angles_rad: list[float] = Field(default_factory=lambda: list(SONAR_ANGLES_RAD), min_length=1, max_length=16)
    min_range_m: float = Field(default=0.02, ge=0.0)
    max_range_m: float = Field(default=6.0, gt=0.1, le=50.0)
    beam_width_rad: float = Field(default=0.5, gt=0.0, lt=3.2)


class ImuParams(Section):
    """The IMU read through the sensor board (datasheet noise figures, body-frame mounting)."""

    mount_rpy_rad: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0), description="Roll, pitch, yaw of the IMU's axes in the body frame."
    )
    gyro_variance_r2ps2: float = Field(default=0.005**2, ge=0.0)
    accel_variance_m2ps4: float = Field(default=0.35**2, ge=0.0)
    mag_variance_t2: float = Field(default=(0.2e-6) ** 2, ge=0.0)


class GpsParams(Section):
    """How NMEA figures become a covariance."""

    uere_m: float = Field(default=2.5, gt=0.0, le=50.0, description="User equivalent range error: sigma = UERE*HDOP.")
    velocity_variance_m2ps2: float = Field(default=0.1**2, ge=0.0)


class CameraParams(Section):
    """The forward camera: an OpenCV VideoCapture source and its calibration."""

    source: str = Field(default="0", description="Device index (0 is /dev/video0), a device path or a stream URL.")
    rate_hz: float = Field(default=10.0, gt=0.0, le=60.0)
    width_px: int = Field(default=640, ge=160, le=1920)
    height_px: int = Field(default=480, ge=120, le=1080)
    fx_px: float = Field(default=520.0, gt=0.0)
    fy_px: float = Field(default=520.0, gt=0.0)
    cx_px: float = Field(default=320.0, ge=0.0)
    cy_px: float = Field(default=240.0, ge=0.0)
    mount_height_m: float = Field(default=0.45, ge=0.0, le=3.0)
    jpeg_quality: int = Field(default=80, ge=10, le=100)
    reopen_period_s: float = Field(default=1.0, gt=0.0, le=30.0)


class Rates(Section):
    """Rates of the keys the gateway decimates (the others follow their sensor), Hz."""

    wheels_hz: float = Field(default=50.0, gt=0.0, le=1000.0)
    bumper_hz: float = Field(default=20.0, gt=0.0, le=1000.0)


class GatewayTable(Section):
    """The robot's hardware."""

    ports: SerialPorts = Field(default_factory=SerialPorts)
    drive: Drive = Field(default_factory=Drive)
    sonar: SonarParams = Field(default_factory=SonarParams)
    imu: ImuParams = Field(default_factory=ImuParams)
    gps: GpsParams = Field(default_factory=GpsParams)
    camera: CameraParams = Field(default_factory=CameraParams)
    rates: Rates = Field(default_factory=Rates)
    use_camera: bool = Field(default=True, description="Open the camera (off for a bench test of the boards).")


class GatewaySettings(CommonSettings):
    """Settings of ``magellan run gateway``."""

    gateway: GatewayTable = Field(default_factory=GatewayTable)
