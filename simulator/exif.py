"""EXIF for a simulated photo: GPS position, capture time and lens, as a drone camera writes them.

GPSAltitude carries the same WGS84 ellipsoidal altitude as the flight log (our files'
convention, ARCHITECTURE.md), not the EGM96 height some drones record.
"""

from __future__ import annotations

import io
from datetime import datetime
from fractions import Fraction

import piexif

from geometry.camera import Camera


def _rational(value: float, denominator: int) -> tuple[int, int]:
    return round(value * denominator), denominator


def _dms(degrees: float) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    """Unsigned degrees as EXIF degrees/minutes/seconds; seconds to 1e-6 (3 cm is 1e-3 s of arc)."""
    value = abs(degrees)
    whole = int(value)
    minutes = int((value - whole) * 60.0)
    seconds = (value - whole - minutes / 60.0) * 3600.0
    return (whole, 1), (minutes, 1), _rational(seconds, 1_000_000)


def exif_bytes(lat: float, lon: float, alt_m: float, time_utc: datetime, camera: Camera) -> bytes:
    """The EXIF block (APP1 payload) for a photo taken at (lat, lon, alt_m) at ``time_utc``."""
    focal35 = camera.focal_mm * 43.27 / (camera.sensor_width_mm**2 + camera.sensor_height_mm**2) ** 0.5
    stamp = time_utc.strftime("%Y:%m:%d %H:%M:%S")
    seconds = time_utc.second + time_utc.microsecond / 1e6
    gps = {
        piexif.GPSIFD.GPSVersionID: (2, 3, 0, 0),
        piexif.GPSIFD.GPSLatitudeRef: b"N" if lat >= 0 else b"S",
        piexif.GPSIFD.GPSLatitude: _dms(lat),
        piexif.GPSIFD.GPSLongitudeRef: b"E" if lon >= 0 else b"W",
        piexif.GPSIFD.GPSLongitude: _dms(lon),
        piexif.GPSIFD.GPSAltitudeRef: 0 if alt_m >= 0 else 1,
        piexif.GPSIFD.GPSAltitude: _rational(abs(alt_m), 1000),
        piexif.GPSIFD.GPSTimeStamp: ((time_utc.hour, 1), (time_utc.minute, 1), _rational(seconds, 1000)),
        piexif.GPSIFD.GPSDateStamp: time_utc.strftime("%Y:%m:%d").encode(),
    }
    zeroth = {piexif.ImageIFD.Make: b"towerscan", piexif.ImageIFD.Model: b"simulator " + camera.name.encode(),
              piexif.ImageIFD.DateTime: stamp.encode()}
    focal = Fraction(camera.focal_mm).limit_denominator(1000)
    exif = {piexif.ExifIFD.DateTimeOriginal: stamp.encode(),
            piexif.ExifIFD.SubSecTimeOriginal: f"{time_utc.microsecond // 1000:03d}".encode(),
            piexif.ExifIFD.FocalLength: (focal.numerator, focal.denominator),
            piexif.ExifIFD.FocalLengthIn35mmFilm: round(focal35)}
    return piexif.dump({"0th": zeroth, "Exif": exif, "GPS": gps})


def with_exif(jpeg: bytes, exif: bytes) -> bytes:
    """The JPEG with the EXIF block inserted."""
    out = io.BytesIO()
    piexif.insert(exif, jpeg, out)
    return out.getvalue()


def read_gps(jpeg: bytes) -> tuple[float, float, float]:
    """(lat, lon, alt_m) from a JPEG's EXIF (the inverse of :func:`exif_bytes`, for checks)."""
    gps = piexif.load(jpeg)["GPS"]

    def degrees(dms: tuple, ref: bytes, negative: bytes) -> float:
        value = sum(n / d / 60.0**i for i, (n, d) in enumerate(dms))
        return -value if ref == negative else value

    altitude = gps[piexif.GPSIFD.GPSAltitude][0] / gps[piexif.GPSIFD.GPSAltitude][1]
    return (degrees(gps[piexif.GPSIFD.GPSLatitude], gps[piexif.GPSIFD.GPSLatitudeRef], b"S"),
            degrees(gps[piexif.GPSIFD.GPSLongitude], gps[piexif.GPSIFD.GPSLongitudeRef], b"W"),
            -altitude if gps[piexif.GPSIFD.GPSAltitudeRef] == 1 else altitude)
