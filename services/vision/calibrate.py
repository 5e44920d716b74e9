"""``magellan vision calibrate``: the quadratic regression that corrects Eq. 26's a priori distance.

The paper took a priori measures at known distances and regressed the true
distance on them with a quadratic. Samples here are (a priori forward
distance, true forward distance) pairs: from the simulator's labelled
renderer by default, or from a CSV of your own robot's (columns
``prior_m,true_m``). The coefficients go to a TOML file that the vision
service reads (``[vision] calibration``).
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas.files import FileError
from services.vision.dataset import generate
from services.vision.detector import Detector
from services.vision.settings import VisionTable


@dataclass(frozen=True)
class Calibration:
    """d = c0 + c1 prior + c2 prior^2 for whole cones and for bodies alone, and how well they fit."""

    coefficients: tuple[float, float, float]
    body_coefficients: tuple[float, float, float]
    samples: int
    mean_relative_error: float


Pair = tuple[float, float, bool]
"""(a priori forward distance, true forward distance, whole cone?)."""


def pairs_from_renderer(count: int, seed: int, table: VisionTable) -> list[Pair]:
    """A pair for every rendered cone the uncorrected detector finds (bearing within 3 degrees)."""
    identity = (0.0, 1.0, 0.0)
    raw = table.model_copy(
        deep=True, update={"distance_coefficients": identity, "body_distance_coefficients": identity}
    )
    raw.tracking.max_distance_m = 1e9
    detector = Detector(raw)
    samples, camera = generate(count, seed=seed)
    pairs = []
    for sample in samples:
        found = detector.detect(sample.image, camera)
        for truth in sample.cones:
            if truth.distance_m > 17.0:
                continue
            match = [d for d in found if abs(d.bearing_rad - truth.bearing_rad) < math.radians(3)]
            if match:
                pairs.append((match[0].prior_m, truth.forward_m, match[0].whole))
    return pairs


def pairs_from_csv(path: Path) -> list[Pair]:
    """Pairs from a CSV with columns prior_m, true_m and optionally whole (1 or 0; 1 if absent)."""
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows or not {"prior_m", "true_m"} <= set(rows[0]):
        raise FileError(path, 1, "expected a header with the columns prior_m, true_m")
    out = []
    for line, row in enumerate(rows, start=2):
        try:
            out.append((float(row["prior_m"]), float(row["true_m"]), row.get("whole", "1").strip() != "0"))
        except ValueError:
            raise FileError(path, line, f"not a number in {row}") from None
    return out


def _quadratic(pairs: list[Pair]) -> tuple[tuple[float, float, float], np.ndarray]:
    prior = np.array([p for p, _, _ in pairs])
    true = np.array([t for _, t, _ in pairs])
    c2, c1, c0 = np.polyfit(prior, true, 2, w=1.0 / true)  # weighted: relative errors count the same
    predicted = c0 + c1 * prior + c2 * prior**2
    return (float(c0), float(c1), float(c2)), np.abs(predicted - true) / true


def fit(pairs: list[Pair]) -> Calibration:
    """Least-squares quadratics, one for whole cones and one for bodies alone."""
    whole = [p for p in pairs if p[2]]
    body = [p for p in pairs if not p[2]]
    if len(whole) < 6 or len(body) < 6:
        raise ValueError(f"need at least 6 samples of each kind, have {len(whole)} whole and {len(body)} bodies")
    c_whole, e_whole = _quadratic(whole)
    c_body, e_body = _quadratic(body)
    return Calibration(c_whole, c_body, len(pairs), float(np.mean(np.concatenate((e_whole, e_body)))))


def write(path: Path, calibration: Calibration) -> None:
    """A TOML file the vision service reads (``[vision] calibration``)."""
    a, b = calibration.coefficients, calibration.body_coefficients
    path.write_text(
        "# magellan vision calibrate: d = c0 + c1 d_prior + c2 d_prior^2 (Eq. 26 corrected)\n"
        f"# {calibration.samples} samples, mean relative error {calibration.mean_relative_error:.4f}\n"
        f"distance_coefficients = [{a[0]:.6f}, {a[1]:.6f}, {a[2]:.6f}]\n"
        f"body_distance_coefficients = [{b[0]:.6f}, {b[1]:.6f}, {b[2]:.6f}]\n"
    )


def read(path: Path) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(whole, body) coefficients of a calibration file; ``FileError`` if it is not one."""
    try:
        data = tomllib.loads(path.read_text())
        whole = tuple(float(v) for v in data["distance_coefficients"])
        body = tuple(float(v) for v in data["body_distance_coefficients"])
        if len(whole) != 3 or len(body) != 3:
            raise ValueError("three coefficients each")
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as error:
        raise FileError(path, None, f"not a calibration file: {error}") from None
    return (whole[0], whole[1], whole[2]), (body[0], body[1], body[2])
