"""``cracks.csv`` (one row per reported crack) and ``cracks.geojson`` (WGS84 lines and points).

Both list the cracks the report shows (review rejections left out), most severe first, with
the numbers as cracks.json gives them plus the class of the condition rating (the inspector's
where the review gives one), the reviewer's decision (accept, unsure; empty: none) and note.
GeoJSON (RFC 7946) positions are [lon, lat, ellipsoidal height]; each crack is a
``MultiLineString`` (main path, then branches) and a ``Point`` at its middle vertex, so a GIS
can label or cluster them.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from core.atomic import write_bytes_atomic
from geometry.geodesy import enu_to_wgs84
from reports.rating import WidthClass, crack_class
from reports.review import Review

CSV_COLUMNS = ("id", "class", "length_mm", "max_width_mm", "mean_width_mm", "median_width_mm", "p95_width_mm",
               "width_uncertainty_mm", "below_resolution", "area_mm2", "orientation", "azimuth_deg", "face", "u_m",
               "height_m", "images", "confidence", "lat", "lon", "alt_m", "review", "note")


def _properties(crack: dict[str, Any], classes: list[WidthClass], gsd_mm: float | None,
                review: Review) -> dict[str, Any]:
    location = crack["location"]
    return {
        "id": crack["id"],
        "class": crack_class(crack, classes, gsd_mm).number,
        **{key: crack.get(key) for key in CSV_COLUMNS[2:11]},
        "below_resolution": bool(crack.get("below_resolution", False)),
        **{key: location.get(key) for key in ("azimuth_deg", "face", "u_m", "height_m")},
        "images": list(crack.get("images", [])),
        "confidence": crack.get("confidence"),
        "review": review.decision(crack["id"]),
        "note": review.note(crack["id"]),
    }


def _middle(crack: dict[str, Any]) -> np.ndarray:
    points = np.asarray(crack["polyline_m"], dtype=float)
    return points[len(points) // 2]


def write_csv(path: Path, cracks: list[dict[str, Any]], classes: list[WidthClass], gsd_mm: float | None,
              review: Review, origin: dict[str, float] | None) -> Path:
    """Write ``cracks.csv``; lat/lon/alt (of the middle vertex) only when the origin is known."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    middles = (enu_to_wgs84(origin, np.array([_middle(c) for c in cracks])) if origin and cracks
               else [None] * len(cracks))
    for crack, middle in zip(cracks, middles, strict=True):
        row = _properties(crack, classes, gsd_mm, review)
        row["images"] = ";".join(row["images"])
        if middle is not None:
            row.update(lat=f"{middle[0]:.9f}", lon=f"{middle[1]:.9f}", alt_m=f"{middle[2]:.3f}")
        writer.writerow({key: "" if row.get(key) is None else row[key] for key in CSV_COLUMNS})
    return write_bytes_atomic(path, buffer.getvalue().encode("utf-8"))


def _lon_lat_alt(origin: dict[str, float], enu: np.ndarray) -> list[list[float]]:
    lla = enu_to_wgs84(origin, enu)
    return [[round(float(lon), 9), round(float(lat), 9), round(float(alt), 4)] for lat, lon, alt in lla]


def geojson_document(cracks: list[dict[str, Any]], classes: list[WidthClass], gsd_mm: float | None,
                     review: Review, origin: dict[str, float]) -> dict[str, Any]:
    """The FeatureCollection of the cracks (two features each: the lines and a label point)."""
    features = []
    for crack in cracks:
        properties = _properties(crack, classes, gsd_mm, review)
        lines = [_lon_lat_alt(origin, np.asarray(p["polyline_m"], dtype=float))
                 for p in [crack, *crack.get("branches", [])]]
        features.append({"type": "Feature", "id": f"{crack['id']}",
                         "geometry": {"type": "MultiLineString", "coordinates": lines},
                         "properties": {**properties, "feature": "crack"}})
        features.append({"type": "Feature", "id": f"{crack['id']}:point",
                         "geometry": {"type": "Point", "coordinates": _lon_lat_alt(origin, _middle(crack)[None])[0]},
                         "properties": {**properties, "feature": "crack_point"}})
    return {"type": "FeatureCollection",
            "towerscan": {"source": "cracks.json", "heights": "WGS84 ellipsoidal (m)", "origin": origin,
                          "width_classes_mm": [c.lower_mm for c in classes[1:]]},
            "features": features}


def write_geojson(path: Path, cracks: list[dict[str, Any]], classes: list[WidthClass], gsd_mm: float | None,
                  review: Review, origin: dict[str, float]) -> Path:
    """Write ``cracks.geojson``."""
    document = geojson_document(cracks, classes, gsd_mm, review, origin)
    return write_bytes_atomic(path, (json.dumps(document, indent=1, allow_nan=False) + "\n").encode("utf-8"))
