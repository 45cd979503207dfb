"""The files beside the images: the flight-log CSV, DJI ``.SRT`` subtitles and ODM's ``gcp_list.txt``.

Each reader returns plain records; a malformed file is a one-line :class:`UserError`
naming the file and line. Positions stay geodetic (lat, lon, ellipsoidal alt) here;
the stage converts them to the job's ENU frame with ``geometry.geodesy``.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError

from core.documents import FLIGHT_LOG_COLUMNS
from core.errors import UserError


@dataclass(frozen=True)
class LogRow:
    """One row of the flight log (CONTRACTS.md, "Flight log CSV")."""

    image: str
    time: datetime
    lat: float
    lon: float
    alt_m: float
    yaw_deg: float
    gimbal_pitch_deg: float


def read_flight_log(path: Path) -> list[LogRow]:
    """Rows of a flight-log CSV in file order; ``image`` is a file name or, for video, empty."""
    path = Path(path)
    rows: list[LogRow] = []
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in FLIGHT_LOG_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise UserError(f"{path}: flight log lacks column(s) {', '.join(missing)}")
        for line, row in enumerate(reader, start=2):
            try:
                rows.append(LogRow(row["image"], datetime.fromisoformat(row["time_utc"].replace("Z", "+00:00")),
                                   float(row["lat"]), float(row["lon"]), float(row["alt_m"]),
                                   float(row["yaw_deg"] or "nan"), float(row["gimbal_pitch_deg"] or "nan")))
            except (TypeError, ValueError) as err:
                raise UserError(f"{path}:{line}: bad flight-log row ({err})") from err
    return rows


@dataclass(frozen=True)
class SrtFix:
    """One subtitle block of a DJI video: its time span and the fix it carries."""

    start_s: float
    end_s: float
    lat: float
    lon: float
    alt_m: float | None
    """Absolute altitude when the block has one (``abs_alt``, ``altitude``), else the GPS(...) third value."""


_TIME = re.compile(r"(\d+):(\d+):(\d+)[,.](\d+)\s*-->\s*(\d+):(\d+):(\d+)[,.](\d+)")
# The forms ODM's SRT parser knows: "[latitude: x] [longitude: y]" (also DJI's "longtitude"),
# "GPS(lon, lat, alt)" of older firmware, "[abs_alt: z]" / "[altitude: z]".
_LAT = re.compile(r"latitude\s*:\s*([-+]?\d+\.\d+)")
_LON = re.compile(r"longt?itude\s*:\s*([-+]?\d+\.\d+)")
_ALT = re.compile(r"(?:abs_alt|altitude)\s*:\s*([-+]?\d+(?:\.\d+)?)")
_GPS = re.compile(r"GPS\s*\(\s*([-+]?\d+\.\d+)\s*,\s*([-+]?\d+\.\d+)\s*,\s*([-+]?\d+(?:\.\d+)?)")


def _seconds(h: str, m: str, s: str, frac: str) -> float:
    return int(h) * 3600 + int(m) * 60 + int(s) + int(frac) / 10 ** len(frac)


def parse_srt(path: Path) -> list[SrtFix]:
    """The GPS fixes of a DJI ``.SRT`` sidecar in time order (blocks without a fix are skipped)."""
    path = Path(path)
    fixes: list[SrtFix] = []
    text = path.read_text(encoding="utf-8", errors="replace")
    for block in re.split(r"\n\s*\n", text.replace("\r\n", "\n")):
        times = _TIME.search(block)
        if not times:
            continue
        start, end = _seconds(*times.groups()[:4]), _seconds(*times.groups()[4:])
        lat, lon, alt = _LAT.search(block), _LON.search(block), _ALT.search(block)
        gps = _GPS.search(block)
        if lat and lon:
            fixes.append(SrtFix(start, end, float(lat.group(1)), float(lon.group(1)),
                                float(alt.group(1)) if alt else None))
        elif gps:  # GPS(lon, lat, alt): longitude first in this older form
            fixes.append(SrtFix(start, end, float(gps.group(2)), float(gps.group(1)), float(gps.group(3))))
    if not fixes:
        raise UserError(f"{path}: no GPS fixes found in the subtitle file")
    return fixes


def interpolate_fixes(times_s: np.ndarray, fix_times_s: np.ndarray, lat_lon_alt: np.ndarray) -> np.ndarray:
    """(lat, lon, alt) at ``times_s``, linear between fixes and held at the ends."""
    return np.stack([np.interp(times_s, fix_times_s, lat_lon_alt[:, k]) for k in range(3)], axis=-1)


@dataclass(frozen=True)
class GcpObservation:
    """One line of ``gcp_list.txt``: a control point seen at a pixel of an image."""

    name: str
    lat: float
    lon: float
    alt_m: float
    image: str
    pixel: tuple[float, float]


def _crs(header: str, path: Path) -> CRS:
    # ODM accepts "WGS84 UTM 32N" as well as PROJ strings and EPSG codes.
    utm = re.fullmatch(r"WGS84 UTM (\d+)([NS])", header.strip(), flags=re.IGNORECASE)
    try:
        if utm:
            return CRS.from_dict({"proj": "utm", "zone": int(utm.group(1)), "south": utm.group(2).upper() == "S",
                                  "ellps": "WGS84"})
        return CRS.from_user_input(header.strip())
    except CRSError as err:
        raise UserError(f"{path}:1: unknown coordinate system {header.strip()!r}") from err


def read_gcp_list(path: Path) -> list[GcpObservation]:
    """Observations of an ODM ``gcp_list.txt``: a CRS line, then ``x y z px py image [name]``.

    Coordinates are converted to WGS84 (lat, lon, ellipsoidal height); a point without a
    name is named by its coordinates, so its observations still group together.
    """
    path = Path(path)
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines()]
    if not lines or not lines[0]:
        raise UserError(f"{path}: empty GCP file (the first line must name the coordinate system)")
    transformer = Transformer.from_crs(_crs(lines[0], path), CRS.from_epsg(4979), always_xy=True)
    out: list[GcpObservation] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 6:
            raise UserError(f"{path}:{number}: expected 'x y z pixel_x pixel_y image [name]'")
        try:
            x, y, z, px, py = (float(v) for v in fields[:5])
        except ValueError as err:
            raise UserError(f"{path}:{number}: {err}") from err
        lon, lat, alt = transformer.transform(x, y, z)
        name = fields[6] if len(fields) > 6 else f"{x:.3f},{y:.3f},{z:.3f}"
        out.append(GcpObservation(name, lat, lon, alt, fields[5], (px, py)))
    return out
