"""GNSS over NMEA 0183: sentences (pynmea2) to ``GpsFix``, and the serial reader that feeds them.

A receiver sends one burst per epoch; we read RMC (speed and course over
ground, validity) and GGA (position, fix quality, satellites, HDOP,
altitude). A fix is published on each GGA with a valid fix, carrying the
velocity of the RMC of the same epoch (same UTC time) when there was one.
The position covariance is (UERE * HDOP)^2 east and north, four times that
up, the usual rule when the receiver says nothing better; the altitude is
ellipsoidal (GGA's MSL altitude plus its geoid separation). Sentences that
fail their checksum or do not parse are counted and skipped.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from datetime import time as utc_time

import pynmea2
import serial

from schemas.base import Header, Vector3
from schemas.messages import FixQuality, GpsFix
from services.common.codec import Counters
from services.gateway.settings import GpsParams

MAX_LATITUDE_DEG, MAX_LONGITUDE_DEG = 90.0, 180.0

log = logging.getLogger(__name__)
KNOT_MPS = 1852.0 / 3600.0
MAX_SENTENCE = 120
"""NMEA allows 82 characters; anything much longer is line noise."""


@dataclass
class NmeaParser:
    """Turns sentences into fixes; counts what it skips under ``gps.<reason>``."""

    params: GpsParams
    counters: Counters
    velocity: tuple[utc_time, Vector3] | None = None

    def sentence(self, line: str, stamp_ns: int) -> GpsFix | None:
        """One line from the receiver; the fix it completes, if any."""
        line = line.strip()
        if not line:
            return None
        if len(line) > MAX_SENTENCE or not line.startswith("$"):
            self._skip("bad_sentences")
            return None
        try:
            message = pynmea2.parse(line, check=True)
        except (pynmea2.ParseError, ValueError, IndexError) as error:
            self._skip("bad_sentences")
            log.debug("skipped %r: %s", line, error)
            return None
        try:
            if isinstance(message, pynmea2.RMC):
                self._rmc(message)
                return None
            if isinstance(message, pynmea2.GGA):
                return self._gga(message, stamp_ns)
        except (ValueError, TypeError, AttributeError) as error:  # a well-formed sentence with nonsense fields
            self._skip("bad_fields")
            log.debug("skipped %r: %s", line, error)
            return None
        self._skip("other_sentences")
        return None

    def _skip(self, reason: str) -> None:
        self.counters.add(f"gps.{reason}")

    def _rmc(self, rmc: pynmea2.RMC) -> None:
        if rmc.status != "A" or rmc.spd_over_grnd in (None, ""):
            self.velocity = None
            return
        speed = float(rmc.spd_over_grnd) * KNOT_MPS
        course = math.radians(float(rmc.true_course or 0.0))  # clockwise from true north
        self.velocity = (rmc.timestamp, Vector3(x=speed * math.sin(course), y=speed * math.cos(course)))

    def _gga(self, gga: pynmea2.GGA, stamp_ns: int) -> GpsFix | None:
        quality = int(gga.gps_qual or 0)
        if quality == FixQuality.INVALID or not gga.lat or not gga.lon:
            self._skip("no_fix")
            return None
        hdop = float(gga.horizontal_dil or 99.99)
        sigma2 = (self.params.uere_m * hdop) ** 2
        altitude = float(gga.altitude or 0.0) + float(gga.geo_sep or 0.0)
        velocity = None
        if self.velocity is not None and self.velocity[0] == gga.timestamp:
            velocity = self.velocity[1]
        if (
            not -MAX_LATITUDE_DEG <= gga.latitude <= MAX_LATITUDE_DEG
            or not -MAX_LONGITUDE_DEG <= gga.longitude <= MAX_LONGITUDE_DEG
        ):
            raise ValueError(f"position {gga.latitude}, {gga.longitude}")
        return GpsFix(
            header=Header(stamp_ns=stamp_ns, frame_id="wgs84"),
            latitude_deg=gga.latitude,
            longitude_deg=gga.longitude,
            altitude_m=altitude,
            fix_quality=FixQuality(quality) if quality in FixQuality._value2member_map_ else FixQuality.GPS,
            satellites=min(128, int(gga.num_sats or 0)),
            hdop=min(99.99, hdop),
            position_covariance_m2=[sigma2, 0, 0, 0, sigma2, 0, 0, 0, 4 * sigma2],
            velocity_enu_mps=velocity,
            velocity_variance_m2ps2=self.params.velocity_variance_m2ps2 if velocity is not None else 0.0,
        )


@dataclass
class GpsReader:
    """Reads the receiver's serial port line by line, reopening it when it goes away."""

    port: str
    baud: int
    parser: NmeaParser
    publish: Callable[[GpsFix], None]
    now_ns: Callable[[], int]
    reconnect_period_s: float = 0.5

    def run(self, stop: threading.Event) -> None:
        """The worker loop."""
        warned = False
        while not stop.is_set():
            try:
                device = serial.Serial(self.port, self.baud, timeout=0.1)
            except (serial.SerialException, OSError, ValueError) as error:
                if not warned:
                    log.warning("gps: cannot open %s (%s); retrying", self.port, error)
                    warned = True
                self.parser.counters.add("gps.open_failures")
                stop.wait(self.reconnect_period_s)
                continue
            warned = False
            log.info("gps: opened %s", self.port)
            try:
                self._serve(device, stop)
            finally:
                device.close()

    def _serve(self, device: serial.Serial, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                raw = device.readline(MAX_SENTENCE * 2)
            except (serial.SerialException, OSError, TypeError) as error:
                log.warning("gps: %s went away (%s); reconnecting", self.port, error)
                self.parser.counters.add("gps.disconnects")
                return
            if raw:
                fix = self.parser.sentence(raw.decode("ascii", errors="replace"), self.now_ns())
                if fix is not None:
                    self.publish(fix)
