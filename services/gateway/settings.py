"""Settings of the gateway service (table ``[gateway]`` of the settings file).

The defaults describe the paper's robot as the simulator models it (the same
wheel, encoder, sonar and camera figures), so a stack tuned in simulation
runs on the robot with only the device paths changed.
"""

from __future__ import annotations

from pydantic import Field

from services.common.settings import CommonSettings, Section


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
    """The forward camera: an OpenCV VideoCapture source (its pose and intrinsics are in the robot description)."""

    source: str = Field(default="0", description="Device index (0 is /dev/video0), a device path or a stream URL.")
    rate_hz: float = Field(default=10.0, gt=0.0, le=60.0)
    jpeg_quality: int = Field(default=80, ge=10, le=100)
    reopen_period_s: float = Field(default=1.0, gt=0.0, le=30.0)


class GatewayRates(Section):
    """Rates of the keys the gateway decimates (the others follow their sensor), Hz."""

    wheels_hz: float = Field(default=50.0, gt=0.0, le=1000.0)
    bumper_hz: float = Field(default=20.0, gt=0.0, le=1000.0)


class GatewayTable(Section):
    """The robot's hardware."""

    ports: SerialPorts = Field(default_factory=SerialPorts)
    imu: ImuParams = Field(default_factory=ImuParams)
    gps: GpsParams = Field(default_factory=GpsParams)
    camera: CameraParams = Field(default_factory=CameraParams)
    rates: GatewayRates = Field(default_factory=GatewayRates)
    use_camera: bool = Field(default=True, description="Open the camera (off for a bench test of the boards).")


class GatewaySettings(CommonSettings):
    """Settings of ``magellan run gateway``."""

    gateway: GatewayTable = Field(default_factory=GatewayTable)
