"""QGroundControl ``.plan`` (JSON): the MAVLink mission PX4 and ArduPilot fly.

Format from QGC's developer guide (mavlink/qgroundcontrol, ``docs/en/qgc-dev-guide/file_formats/plan.md``):
``fileType`` "Plan", ``version`` 1, a ``mission`` of ``version`` 2 whose ``items`` are
``SimpleItem`` MISSION_ITEMs (``command``, ``frame``, seven ``params``, ``doJumpId`` from 1),
and ``plannedHomePosition`` = [lat, lon, AMSL alt]. QGC writes NaN params as ``null``.
``AltitudeMode`` 1 is QGC's AltitudeModeRelative (its ``QGroundControlQmlGlobal::AltMode``).

Per shooting waypoint, in this order and why (in both autopilots the DO items that follow a
NAV item run once that NAV item completes, i.e. after its hold):

1. ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (1000): pitch set on the way in; flags
   ROLL_LOCK | PITCH_LOCK (4 | 8) make the pitch relative to the horizon, our convention.
2. ``MAV_CMD_NAV_WAYPOINT`` (16), frame 3 (MAV_FRAME_GLOBAL_RELATIVE_ALT: height above home),
   param1 hold = ``hover_s`` to settle, param2 a small acceptance radius, param4 yaw = heading.
3. ``MAV_CMD_IMAGE_START_CAPTURE`` (2000): param2 interval = ``shot_interval_s``, param3
   count = shots, param4 sequence number only for single captures (MAVLink's rule).
4. ``MAV_CMD_NAV_DELAY`` (93) for shots x interval, so the burst is taken hovering.

The mission starts with ``MAV_CMD_NAV_TAKEOFF`` (22) over home to the first waypoint's height
and ``MAV_CMD_DO_CHANGE_SPEED`` (178); it ends hovering at the last waypoint (no RTL: a
straight return could cross the structure).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from core.atomic import write_text_atomic
from flightplan.export.common import (
    height_above_takeoff_m,
    home_geodetic,
    mission_parameters,
    require_geodetic,
    require_reference,
)
from flightplan.plan import Plan, Waypoint

log = logging.getLogger(__name__)

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_DELAY = 93
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_CMD_IMAGE_START_CAPTURE = 2000

MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
GIMBAL_MANAGER_FLAGS_ROLL_LOCK = 4
GIMBAL_MANAGER_FLAGS_PITCH_LOCK = 8
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
QGC_ALTITUDE_MODE_RELATIVE = 1

# Waypoint acceptance radius (param2): small, because the autopilot starts the hold when inside
# it; PX4's default (NAV_ACC_RAD, 2 m) is larger than our standoffs.
ACCEPTANCE_RADIUS_M = 0.25


class _Items:
    """Numbered mission items (doJumpId from 1, as QGC numbers them)."""

    def __init__(self) -> None:
        self.items: list[dict[str, Any]] = []

    def command(self, command: int, params: list[float | None]) -> None:
        self.items.append({"type": "SimpleItem", "autoContinue": True, "command": command,
                           "doJumpId": len(self.items) + 1, "frame": MAV_FRAME_MISSION, "params": params})

    def located(self, command: int, params: list[float | None], lat: float, lon: float, height_m: float) -> None:
        self.items.append({"type": "SimpleItem", "autoContinue": True, "command": command,
                           "doJumpId": len(self.items) + 1, "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           "params": [*params, lat, lon, height_m], "Altitude": height_m,
                           "AltitudeMode": QGC_ALTITUDE_MODE_RELATIVE, "AMSLAltAboveTerrain": None})


def planned_home_amsl(plan: Plan) -> tuple[list[float], list[str]]:
    """[lat, lon, AMSL alt] of home and warnings: AMSL = ellipsoidal - ``reference.geoid_height_m``.

    Without ``geoid_height_m`` the ellipsoidal value is used (off by the undulation, up to
    about +-100 m): QGC only shows it and flies the relative heights, but a warning says so.
    """
    lat, lon, alt = home_geodetic(plan)
    geoid = require_reference(plan, "mission.plan").get("geoid_height_m")
    if geoid is None:
        return [lat, lon, alt], ["mission.plan: plannedHomePosition altitude is WGS84 ellipsoidal, not AMSL "
                                 "(set structure.reference.geoid_height_m); the waypoints fly heights above "
                                 "home and are unaffected"]
    return [lat, lon, alt - float(geoid)], []


def _shooting_items(items: _Items, wp: Waypoint, height: float, hover_s: float, interval_s: float,
                    sequence: int) -> None:
    items.command(MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                  [float(wp.gimbal_pitch_deg) + 0.0, 0.0, None, None,
                   GIMBAL_MANAGER_FLAGS_ROLL_LOCK | GIMBAL_MANAGER_FLAGS_PITCH_LOCK, 0, 0])
    items.located(MAV_CMD_NAV_WAYPOINT, [hover_s, ACCEPTANCE_RADIUS_M, 0.0, float(wp.heading_deg) % 360.0],
                  float(wp.lat), float(wp.lon), height)
    items.command(MAV_CMD_IMAGE_START_CAPTURE,
                  [0, interval_s, wp.shots, sequence if wp.shots == 1 else 0, None, None, None])
    if wp.shots * interval_s > 0:
        items.command(MAV_CMD_NAV_DELAY, [wp.shots * interval_s, -1, -1, -1, 0, 0, 0])


def build_qgc_plan(plan: Plan, waypoints: list[Waypoint] | None = None) -> tuple[dict[str, Any], list[str]]:
    """The ``.plan`` document of ``waypoints`` (default: the whole route) and its warnings."""
    waypoints = list(plan.waypoints if waypoints is None else waypoints)
    require_reference(plan, "mission.plan")
    require_geodetic(waypoints, "mission.plan")
    home, warnings = planned_home_amsl(plan)
    home_alt = home_geodetic(plan)[2]
    speed, hover_s, _, interval_s = mission_parameters(plan)

    items = _Items()
    items.located(MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, None], home[0], home[1],
                  height_above_takeoff_m(waypoints[0], home_alt))
    items.command(MAV_CMD_DO_CHANGE_SPEED, [1, speed, -1, 0, 0, 0, 0])  # 1 = ground speed
    sequence = 0
    for wp in waypoints:
        height = height_above_takeoff_m(wp, home_alt)
        if wp.shots > 0:
            sequence += 1
            _shooting_items(items, wp, height, hover_s, interval_s, sequence)
        else:
            items.located(MAV_CMD_NAV_WAYPOINT, [0.0, ACCEPTANCE_RADIUS_M, 0.0, float(wp.heading_deg) % 360.0],
                          float(wp.lat), float(wp.lon), height)
    document = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": MAV_AUTOPILOT_PX4,
            "vehicleType": MAV_TYPE_QUADROTOR,
            "globalPlanAltitudeMode": QGC_ALTITUDE_MODE_RELATIVE,
            "cruiseSpeed": speed,
            "hoverSpeed": speed,
            "items": items.items,
            "plannedHomePosition": home,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }
    return document, warnings


def write_qgc_plan(plan: Plan, path: Path, waypoints: list[Waypoint] | None = None,
                   log_warnings: bool = True) -> Path:
    """Write the QGroundControl mission of ``waypoints`` to ``path`` atomically; warnings are logged.

    A plan without ``structure.reference`` is a :class:`UserError`.
    """
    require_reference(plan, path)
    document, warnings = build_qgc_plan(plan, waypoints)
    if log_warnings:
        for warning in warnings:
            log.warning("%s", warning)
    # allow_nan=False: a NaN would be invalid JSON; unset params are None -> null, as QGC writes them.
    return write_text_atomic(Path(path), json.dumps(document, indent=2, allow_nan=False) + "\n")
