"""DJI WPML mission: a ``.kmz`` (zip) with ``wpmz/template.kml`` and ``wpmz/waylines.wpml``.

Element names and values follow DJI's Cloud API documentation of WPML (dji-sdk/Cloud-API-Doc,
``docs/en/60.api-reference/00.dji-wpml``: template-kml, waylines-wpml, common-element),
namespace ``http://www.dji.com/wpmz/1.0.2`` as in its samples. Choices, and why:

- ``executeHeightMode`` / ``heightMode`` = ``relativeToStartPoint``: heights above the
  take-off point (``plan.home_m``), so no geoid model is needed (see :mod:`flightplan.export`).
  ``wpml:ellipsoidHeight`` in the template carries the WGS84 ellipsoidal altitude as well.
- Heading: ``smoothTransition`` with ``waypointHeadingAngle`` (DJI's "fixed" mode would keep
  the previous heading); the documented type is an integer in [-180, 180], so it is rounded
  (at most 0.5 deg, 6 mm at a 0.7 m standoff). ``followBadArc`` turns the short way.
- Turns: ``toPointAndStopWithDiscontinuityCurvature`` everywhere: straight legs that stop at
  each point, because the planner checked straight legs against the structure and keep-outs;
  a curved turn could cut a corner into them.
- At a shooting waypoint, one ``reachPoint`` action group in sequence: ``gimbalRotate``
  (absolute pitch), ``hover`` for ``hover_s`` to settle, then per shot ``takePhoto`` and
  ``hover`` for ``shot_interval_s`` (the timing the planner budgets, flightplan.timing).
- Finish ``noAction`` and, on RC loss, ``hover``: next to a structure the aircraft stays at a
  known safe point instead of flying home through it. The pilot lands it.
"""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable
from pathlib import Path

from core.atomic import write_bytes_atomic
from flightplan.export.common import (
    heading_180,
    height_above_takeoff_m,
    home_geodetic,
    mission_parameters,
    require_geodetic,
    require_reference,
)
from flightplan.plan import Plan, Waypoint

KML_NS = "http://www.opengis.net/kml/2.2"
WPML_NS = "http://www.dji.com/wpmz/1.0.2"

# DJI enumerations (Common Elements, droneInfo / payloadInfo): Mavic 3 Enterprise (77, 0) with
# its wide camera (66), the body of the ``dji_mavic3`` camera preset.
DEFAULT_DRONE = (77, 0, 66)

# A fixed zip timestamp: the same plan gives byte-identical files (the pipeline hashes inputs).
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)

ET.register_namespace("", KML_NS)
ET.register_namespace("wpml", WPML_NS)


def _kml(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
    element = ET.SubElement(parent, f"{{{KML_NS}}}{tag}")
    if text is not None:
        element.text = text
    return element


def _w(parent: ET.Element, tag: str, value: object | None = None) -> ET.Element:
    """A ``wpml:`` child; floats are written with 6 decimals (1 um, 1e-6 deg)."""
    element = ET.SubElement(parent, f"{{{WPML_NS}}}{tag}")
    if value is not None:
        # round(...) + 0.0 writes -0.0 (a level gimbal) as 0.000000
        element.text = f"{round(value, 6) + 0.0:.6f}" if isinstance(value, float) else str(value)
    return element


def _mission_config(parent: ET.Element, plan: Plan, waypoints: list[Waypoint], home: tuple[float, float, float],
                    drone: tuple[int, int, int], template: bool) -> None:
    speed, _, _, _ = mission_parameters(plan)
    heights = [height_above_takeoff_m(wp, home[2]) for wp in waypoints]
    config = _w(parent, "missionConfig")
    _w(config, "flyToWaylineMode", "safely")
    _w(config, "finishAction", "noAction")
    _w(config, "exitOnRCLost", "executeLostAction")
    _w(config, "executeRCLostAction", "hover")
    # Climb over home to the first waypoint's height (DJI's range starts at 2 m), then fly level:
    # the access leg flightplan.timing budgets.
    _w(config, "takeOffSecurityHeight", float(min(max(2.0, math.ceil(heights[0] * 10) / 10), 1500.0)))
    if template:
        _w(config, "takeOffRefPoint", f"{home[0]:.9f},{home[1]:.9f},{home[2]:.3f}")
    _w(config, "globalTransitionalSpeed", float(speed))
    ceiling = float(plan.mission.get("max_alt_agl_m", 120.0))
    rth = min(ceiling, max(float(plan.structure.get("height_m", 0.0)), max(heights)) + 10.0)
    _w(config, "globalRTHHeight", float(rth))
    drone_info = _w(config, "droneInfo")
    _w(drone_info, "droneEnumValue", drone[0])
    _w(drone_info, "droneSubEnumValue", drone[1])
    payload = _w(config, "payloadInfo")
    _w(payload, "payloadEnumValue", drone[2])
    _w(payload, "payloadPositionIndex", 0)


def _heading_param(parent: ET.Element, wp: Waypoint) -> None:
    param = _w(parent, "waypointHeadingParam")
    _w(param, "waypointHeadingMode", "smoothTransition")
    _w(param, "waypointHeadingAngle", int(round(heading_180(wp.heading_deg))))
    _w(param, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _w(param, "waypointHeadingPathMode", "followBadArc")


def _turn_param(parent: ET.Element) -> None:
    param = _w(parent, "waypointTurnParam")
    _w(param, "waypointTurnMode", "toPointAndStopWithDiscontinuityCurvature")
    _w(param, "waypointTurnDampingDist", 0.0)


def _action(group: ET.Element, action_id: int, func: str, params: dict[str, object]) -> None:
    action = _w(group, "action")
    _w(action, "actionId", action_id)
    _w(action, "actionActuatorFunc", func)
    param = _w(action, "actionActuatorFuncParam")
    for key, value in params.items():
        _w(param, key, value)


def _gimbal_params(pitch_deg: float) -> dict[str, object]:
    return {"gimbalRotateMode": "absoluteAngle", "gimbalPitchRotateEnable": 1,
            "gimbalPitchRotateAngle": float(pitch_deg), "gimbalRollRotateEnable": 0,
            "gimbalRollRotateAngle": 0.0, "gimbalYawRotateEnable": 0, "gimbalYawRotateAngle": 0.0,
            "gimbalRotateTimeEnable": 0, "gimbalRotateTime": 0.0, "payloadPositionIndex": 0}


def _action_group(parent: ET.Element, group_id: int, index: int, wp: Waypoint, hover_s: float,
                  interval_s: float) -> None:
    """gimbalRotate, settle, then takePhoto (+ interval hover) once per shot of the burst."""
    group = _w(parent, "actionGroup")
    _w(group, "actionGroupId", group_id)
    _w(group, "actionGroupStartIndex", index)
    _w(group, "actionGroupEndIndex", index)
    _w(group, "actionGroupMode", "sequence")
    _w(_w(group, "actionTrigger"), "actionTriggerType", "reachPoint")
    actions: list[tuple[str, dict[str, object]]] = [("gimbalRotate", _gimbal_params(wp.gimbal_pitch_deg))]
    if hover_s > 0:  # DJI requires hoverTime > 0
        actions.append(("hover", {"hoverTime": float(hover_s)}))
    for shot in range(wp.shots):
        actions.append(("takePhoto", {"payloadPositionIndex": 0, "fileSuffix": f"wp{wp.id}_s{shot + 1}",
                                      "useGlobalPayloadLensIndex": 1}))
        if interval_s > 0:
            actions.append(("hover", {"hoverTime": float(interval_s)}))
    for action_id, (func, params) in enumerate(actions):
        _action(group, action_id, func, params)


def _point(parent: ET.Element, wp: Waypoint) -> None:
    _kml(_kml(parent, "Point"), "coordinates", f"{wp.lon:.9f},{wp.lat:.9f}")


def _placemarks(folder: ET.Element, plan: Plan, waypoints: list[Waypoint], home_alt: float,
                template: bool) -> None:
    speed, hover_s, _, interval_s = mission_parameters(plan)
    group_id = 0
    for index, wp in enumerate(waypoints):
        placemark = _kml(folder, "Placemark")
        _point(placemark, wp)
        _w(placemark, "index", index)
        height = height_above_takeoff_m(wp, home_alt)
        if template:
            _w(placemark, "useGlobalHeight", 0)
            _w(placemark, "ellipsoidHeight", float(wp.alt_m))
            _w(placemark, "height", height)
            _w(placemark, "useGlobalSpeed", 0)
            _w(placemark, "waypointSpeed", float(speed))
            _w(placemark, "useGlobalHeadingParam", 0)
            _heading_param(placemark, wp)
            _w(placemark, "useGlobalTurnParam", 1)
            _w(placemark, "gimbalPitchAngle", float(wp.gimbal_pitch_deg))
        else:
            _w(placemark, "executeHeight", height)
            _w(placemark, "waypointSpeed", float(speed))
            _heading_param(placemark, wp)
            _turn_param(placemark)
        if wp.shots > 0:
            _action_group(placemark, group_id, index, wp, hover_s, interval_s)
            group_id += 1


def _document(root_children: Callable[[ET.Element], None]) -> bytes:
    root = ET.Element(f"{{{KML_NS}}}kml")
    root_children(_kml(root, "Document"))
    ET.indent(root, space="  ")
    # The declaration is written by hand: ElementTree's uses single quotes, DJI's samples double.
    return ('<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n").encode()


def template_kml(plan: Plan, waypoints: list[Waypoint] | None = None,
                 drone: tuple[int, int, int] = DEFAULT_DRONE) -> bytes:
    """``wpmz/template.kml``: the waypoint template DJI Pilot 2 / FlightHub 2 open for editing."""
    waypoints = list(plan.waypoints if waypoints is None else waypoints)
    require_geodetic(waypoints, "template.kml")
    home = home_geodetic(plan)
    speed, _, _, _ = mission_parameters(plan)

    def fill(document: ET.Element) -> None:
        _w(document, "author", "towerscan")
        _mission_config(document, plan, waypoints, home, drone, template=True)
        folder = _kml(document, "Folder")
        _w(folder, "templateType", "waypoint")
        _w(folder, "templateId", 0)
        coordinates = _w(folder, "waylineCoordinateSysParam")
        _w(coordinates, "coordinateMode", "WGS84")
        _w(coordinates, "heightMode", "relativeToStartPoint")
        _w(folder, "autoFlightSpeed", float(speed))
        _w(folder, "globalHeight", height_above_takeoff_m(waypoints[0], home[2]))
        _w(folder, "caliFlightEnable", 0)
        _w(folder, "gimbalPitchMode", "usePointSetting")
        heading = _w(folder, "globalWaypointHeadingParam")
        _w(heading, "waypointHeadingMode", "followWayline")
        _w(heading, "waypointHeadingPathMode", "followBadArc")
        _w(folder, "globalWaypointTurnMode", "toPointAndStopWithDiscontinuityCurvature")
        _placemarks(folder, plan, waypoints, home[2], template=True)
        payload = _w(folder, "payloadParam")
        _w(payload, "payloadPositionIndex", 0)
        _w(payload, "imageFormat", "wide")

    return _document(fill)


def waylines_wpml(plan: Plan, waypoints: list[Waypoint] | None = None,
                  drone: tuple[int, int, int] = DEFAULT_DRONE) -> bytes:
    """``wpmz/waylines.wpml``: the execution file the aircraft flies."""
    waypoints = list(plan.waypoints if waypoints is None else waypoints)
    require_geodetic(waypoints, "waylines.wpml")
    home = home_geodetic(plan)
    speed, _, _, _ = mission_parameters(plan)

    def fill(document: ET.Element) -> None:
        _mission_config(document, plan, waypoints, home, drone, template=False)
        folder = _kml(document, "Folder")
        _w(folder, "templateId", 0)
        _w(folder, "executeHeightMode", "relativeToStartPoint")
        _w(folder, "waylineId", 0)
        _w(folder, "autoFlightSpeed", float(speed))
        _placemarks(folder, plan, waypoints, home[2], template=False)

    return _document(fill)


def kmz_bytes(plan: Plan, waypoints: list[Waypoint] | None = None,
              drone: tuple[int, int, int] = DEFAULT_DRONE) -> bytes:
    """The ``.kmz`` archive: ``wpmz/template.kml`` and ``wpmz/waylines.wpml``, deflated."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, data in (("wpmz/template.kml", template_kml(plan, waypoints, drone)),
                           ("wpmz/waylines.wpml", waylines_wpml(plan, waypoints, drone))):
            info = zipfile.ZipInfo(name, date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, data)
    return buffer.getvalue()


def write_dji_kmz(plan: Plan, path: Path, waypoints: list[Waypoint] | None = None,
                  drone: tuple[int, int, int] = DEFAULT_DRONE) -> Path:
    """Write the DJI WPML mission of ``waypoints`` (default: the whole route) to ``path`` atomically.

    ``drone`` is (droneEnumValue, droneSubEnumValue, payloadEnumValue) from DJI's tables.
    A plan without ``structure.reference`` is a :class:`UserError`.
    """
    require_reference(plan, path)
    require_geodetic(list(plan.waypoints if waypoints is None else waypoints), path)
    return write_bytes_atomic(Path(path), kmz_bytes(plan, waypoints, drone))
