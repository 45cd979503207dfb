"""The flight log CSV (CONTRACTS.md, "Flight log CSV") and the GPS fixes it and the EXIF carry.

The fixes are the true camera positions plus independent Gaussian errors of
``gps_sigma_m`` on each ENU axis (0.02 m: an RTK receiver; 2 m: a plain one),
converted to WGS84 at the structure's reference.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from core.atomic import write_text_atomic
from core.documents import FLIGHT_LOG_COLUMNS
from geometry.geodesy import enu_to_wgs84


@dataclass(frozen=True)
class LogRow:
    """One image or video frame as the drone logged it."""

    image: str
    time_utc: datetime
    lat: float
    lon: float
    alt_m: float
    yaw_deg: float
    gimbal_pitch_deg: float


def gps_fixes(reference: dict[str, float], positions: np.ndarray, sigma_m: float,
              rng: np.random.Generator) -> np.ndarray:
    """(lat, lon, alt_m) (n, 3) of noisy fixes of ENU ``positions`` (n, 3)."""
    noisy = np.asarray(positions, dtype=float) + rng.normal(0.0, sigma_m, np.shape(positions))
    return enu_to_wgs84(reference, noisy)


def at_time(start: datetime, seconds: float) -> datetime:
    """The UTC time ``seconds`` after ``start``."""
    return start + timedelta(seconds=seconds)


def write_flight_log(path: Path, rows: list[LogRow]) -> Path:
    """Write the CSV atomically; time in ISO 8601 with milliseconds and 'Z'."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(FLIGHT_LOG_COLUMNS)
    for row in rows:
        writer.writerow([row.image, row.time_utc.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z",
                         f"{row.lat:.9f}", f"{row.lon:.9f}", f"{row.alt_m:.4f}",
                         f"{row.yaw_deg + 0.0:.4f}", f"{row.gimbal_pitch_deg + 0.0:.4f}"])  # + 0.0: no "-0.0"
    return write_text_atomic(path, out.getvalue())
