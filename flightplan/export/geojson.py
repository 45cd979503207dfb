"""The route as an RFC 7946 GeoJSON FeatureCollection, for GIS and web maps.

RFC 7946 section 4: positions are [longitude, latitude, height], WGS84, the height in metres
above the WGS84 ellipsoid: exactly our ``alt_m``, so no datum change. One LineString for the
route in flight order, then one Point per waypoint with its properties.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from core.atomic import write_text_atomic
from flightplan.export.common import height_above_takeoff_m, home_geodetic, require_geodetic, require_reference
from flightplan.plan import Plan, Waypoint


def _position(wp: Waypoint) -> list[float]:
    return [float(wp.lon), float(wp.lat), float(wp.alt_m)]


def _point_properties(wp: Waypoint, home_alt: float) -> dict[str, Any]:
    properties: dict[str, Any] = {
        "id": wp.id,
        "kind": wp.kind,
        "heading_deg": float(wp.heading_deg),
        "gimbal_pitch_deg": float(wp.gimbal_pitch_deg) + 0.0,
        "shots": wp.shots,
        "battery": wp.battery,
        "height_above_takeoff_m": height_above_takeoff_m(wp, home_alt),
        "enu_m": [float(wp.x), float(wp.y), float(wp.z)],
    }
    if wp.column is not None:
        properties["column"] = wp.column
    if wp.row is not None:
        properties["row"] = wp.row
    return properties


def build_geojson(plan: Plan, waypoints: list[Waypoint] | None = None) -> dict[str, Any]:
    """The FeatureCollection of ``waypoints`` (default: the whole route)."""
    waypoints = list(plan.waypoints if waypoints is None else waypoints)
    require_reference(plan, "mission.geojson")
    require_geodetic(waypoints, "mission.geojson")
    home_alt = home_geodetic(plan)[2]
    route = {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [_position(wp) for wp in waypoints]},
        "properties": {"kind": "route", "waypoints": len(waypoints),
                       "batteries": len({wp.battery for wp in waypoints}),
                       "images": sum(wp.shots for wp in waypoints)},
    }
    points = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": _position(wp)},
               "properties": _point_properties(wp, home_alt)} for wp in waypoints]
    # RFC 7946 3.1.4: a LineString has two or more positions; a one-point route has none.
    return {"type": "FeatureCollection", "features": [route, *points] if len(waypoints) > 1 else points}


def write_geojson(plan: Plan, path: Path, waypoints: list[Waypoint] | None = None) -> Path:
    """Write ``mission.geojson`` atomically; a plan without ``structure.reference`` is a :class:`UserError`."""
    require_reference(plan, path)
    # RFC 7946 forbids NaN (it is not JSON); allow_nan=False makes a bad value fail loudly.
    return write_text_atomic(Path(path), json.dumps(build_geojson(plan, waypoints), allow_nan=False) + "\n")
