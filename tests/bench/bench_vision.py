"""Benchmark: the paper's cone detector against a plain HSV-threshold detector on the same frames (issue 6).

Run: ``make bench`` or ``.venv/bin/python tests/bench/bench_vision.py [--frames N] [--seed S]``.

Frames: 640x480 from the simulator's renderer (``services/vision/dataset.py``),
day, dusk and night, three courses (an open field; a dark trailer and an
orange ball as distractor; walls and an orange bin), cones at 1-16 m and
+-25 degrees, one frame in six with no cone. Figures per lighting and
detector: recall of cones within 15 m, frames with a false detection,
mean distance error (relative) and bearing error of the matched ones, and
milliseconds per frame for the full frame and for a region of interest
around the true cone (as the tracker's would be). Targets: full frame <= 4 ms
median, ROI <= 1 ms; recall >= 95 %; false detections in <= 1 % of frames;
distance error <= 5 %; bearing error <= 1 degree.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from services.vision.baseline import detect_hsv  # noqa: E402
from services.vision.dataset import LIGHTS, generate  # noqa: E402
from services.vision.detector import Detector  # noqa: E402
from services.vision.settings import VisionTable  # noqa: E402
from services.vision.tracker import Tracker  # noqa: E402

MATCH_RAD = math.radians(3.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=360)
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args()
    print(f"  rendering {args.frames} labelled frames ...", file=sys.stderr, flush=True)
    samples, camera = generate(args.frames, seed=args.seed)
    table = VisionTable()
    detector = Detector(table)
    print(f"bench_vision: {len(samples)} frames 640x480, seed {args.seed}")
    header = f"{'detector':8s} {'light':6s} {'cones':>6s} {'recall %':>9s} {'false %':>8s} {'dist err %':>11s} "
    print(header + f"{'bearing deg':>12s} {'full ms':>8s} {'roi ms':>7s}")
    for name in ("paper", "hsv"):
        for light in (*LIGHTS, "all"):
            chosen = [s for s in samples if light in ("all", s.lighting)]
            cones = hits = false_frames = 0
            dist_err, bear_err, full_ms, roi_ms = [], [], [], []
            for sample in chosen:
                start = time.perf_counter()
                found = detector.detect(sample.image, camera) if name == "paper" else detect_hsv(sample.image, camera)
                full_ms.append(1000 * (time.perf_counter() - start))
                near = [c for c in sample.cones if c.distance_m <= 15.0]
                cones += len(near)
                for truth in near:
                    match = [d for d in found if abs(d.bearing_rad - truth.bearing_rad) < MATCH_RAD]
                    if match:
                        hits += 1
                        d = match[0]
                        dist_err.append(abs(d.distance_m - truth.distance_m) / truth.distance_m)
                        bear_err.append(abs(math.degrees(d.bearing_rad - truth.bearing_rad)))
                        if name == "paper":
                            tracker = Tracker(table.tracking, table.shape)
                            tracker.update(d, 0.0)
                            tracker.P[0, 0] = tracker.P[2, 2] = 0.1
                            roi = tracker.roi(camera)
                            if roi is not None:
                                start = time.perf_counter()
                                detector.detect(sample.image, camera, roi)
                                roi_ms.append(1000 * (time.perf_counter() - start))
                if any(all(abs(d.bearing_rad - c.bearing_rad) >= MATCH_RAD for c in sample.cones) for d in found):
                    false_frames += 1
            recall = 100 * hits / cones if cones else math.nan
            false_pct = 100 * false_frames / len(chosen)
            distance = 100 * statistics.mean(dist_err or [math.nan])
            bearing = statistics.mean(bear_err or [math.nan])
            roi_median = statistics.median(roi_ms) if roi_ms else math.nan
            print(f"{name:8s} {light:6s} {cones:6d} {recall:9.1f} {false_pct:8.1f} {distance:11.2f} {bearing:12.2f} "
                  f"{statistics.median(full_ms):8.2f} {roi_median:7.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
