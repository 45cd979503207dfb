"""What every mission exporter needs: the plan's geodetic reference and home, heights above take-off,
headings, the mission's parameters and its batteries."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.errors import UserError
from flightplan.plan import Plan, Waypoint
from geometry.geodesy import enu_to_wgs84


def require_reference(plan: Plan, where: str | Path) -> dict[str, float]:
    """The plan's geodetic reference; a plan without one is a :class:`UserError` naming ``where``."""
    reference = plan.reference
    if not reference:
        raise UserError(f"{where}: structure.reference is needed for mission files")
    return reference


def require_geodetic(waypoints: list[Waypoint], where: str | Path) -> None:
    """Every waypoint must carry lat/lon/alt_m (the planner sets them when the spec has a reference)."""
    for wp in waypoints:
        if wp.lat is None or wp.lon is None or wp.alt_m is None:
            raise UserError(f"{where}: waypoint {wp.id} has no lat/lon/alt_m; plan with structure.reference set")
    if not waypoints:
        raise UserError(f"{where}: the mission has no waypoints")


def home_geodetic(plan: Plan) -> tuple[float, float, float]:
    """Take-off point (lat, lon, ellipsoidal alt): ``plan.home_m`` converted at the reference.

    Its altitude is reference ``alt_m`` + home z to within (distance from origin)^2 / 2R,
    about 10 um at 10 m: the conversion is PROJ's exact topocentric one.
    """
    reference = require_reference(plan, "plan")
    home = np.asarray([*plan.home_m, 0.0, 0.0][:3], dtype=float)  # a 2-element home is on the ground
    lat, lon, alt = enu_to_wgs84(reference, home)
    return float(lat), float(lon), float(alt)


def height_above_takeoff_m(wp: Waypoint, home_alt_m: float) -> float:
    """Height of ``wp`` above the take-off point, both ellipsoidal (the datum DJI, QGC and Litchi fly)."""
    assert wp.alt_m is not None
    return float(wp.alt_m) - home_alt_m


def heading_180(heading_deg: float) -> float:
    """A compass heading folded into [-180, 180) (DJI's range; 0 north, 90 east)."""
    return (float(heading_deg) + 180.0) % 360.0 - 180.0


def mission_parameters(plan: Plan) -> tuple[float, float, int, float]:
    """(speed m/s, hover s, burst shots, shot interval s) from ``plan.mission`` with the spec's defaults."""
    mission = plan.mission
    return (float(mission.get("speed_m_s", 2.0)), float(mission.get("hover_s", 1.0)),
            int(mission.get("burst", 1)), float(mission.get("shot_interval_s", 0.7)))


def battery_numbers(plan: Plan) -> list[int]:
    """The battery numbers the route uses, in order."""
    return sorted({wp.battery for wp in plan.waypoints})
