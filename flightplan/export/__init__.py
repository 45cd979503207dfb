"""Mission exporters: DJI WPML (.kmz), QGroundControl (.plan), Litchi (.csv) and GeoJSON.

Datums (ARCHITECTURE.md, "Altitudes"): ``alt_m`` on our waypoints is WGS84 ellipsoidal.
DJI, QGC and Litchi all fly heights *relative to the take-off point*, which is the plan's
``home_m``; a waypoint's height above take-off is its ellipsoidal altitude minus the
ellipsoidal altitude of home. That difference needs no geoid: the geoid's slope (the
deflection of the vertical, typically under 10 arcsec, i.e. 0.05 mm per metre) changes it by
about half a millimetre over the ~10 m between take-off and structure. The aircraft must
then take off at ``home_m``: every height is relative to wherever it actually takes off.
Only QGC's ``plannedHomePosition`` is an AMSL altitude; it takes the reference's
``geoid_height_m`` when given (see :mod:`flightplan.export.qgc`).

The helpers here are shared by the exporters; :func:`write_missions` writes them all.
Submodules are imported inside :func:`write_missions` because they import these helpers.
"""

from __future__ import annotations

import re
from pathlib import Path

from flightplan.export import dji_wpml, geojson, litchi, qgc
from flightplan.export.common import battery_numbers, require_geodetic, require_reference
from flightplan.plan import Plan, Waypoint


def mission_warnings(plan: Plan) -> list[str]:
    """What the mission files cannot express exactly, for the lead to add to ``plan.warnings``.

    Pure: it builds the documents without writing them.
    """
    warnings = list(qgc.build_qgc_plan(plan)[1])
    warnings += litchi.litchi_warnings(plan)
    return warnings


def _mission_stems(plan: Plan) -> list[tuple[str, list[Waypoint]]]:
    """(file stem, waypoints): the whole route, then one per battery when there are several."""
    stems = [("mission", list(plan.waypoints))]
    batteries = battery_numbers(plan)
    if len(batteries) > 1:
        stems += [(f"mission_b{number}", plan.battery_waypoints(number)) for number in batteries]
    return stems


def _remove_stale_battery_files(out_dir: Path, keep: set[Path]) -> None:
    """Drop ``mission_bN.*`` left by an earlier run of another plan, so no stale mission gets flown."""
    pattern = re.compile(r"mission_b\d+(_\d{2})?\.(kmz|plan|csv)")
    for path in out_dir.glob("mission_b*.*"):
        if pattern.fullmatch(path.name) and path not in keep:
            path.unlink()


def write_missions(plan: Plan, out_dir: Path) -> list[Path]:
    """Write every mission format into ``out_dir`` and return the paths written.

    The whole route goes to ``mission.kmz``, ``mission.plan``, ``mission.csv`` (or
    ``mission_01.csv``… past Litchi's 99 waypoints) and ``mission.geojson``; with more than
    one battery each battery also gets ``mission_bN.kmz``, ``mission_bN.plan`` and
    ``mission_bN.csv`` (files ``mission_bN.*`` of an earlier plan are removed). The
    caller reports :func:`mission_warnings` (``towerscan plan`` adds them to the plan's warnings).
    """
    out_dir = Path(out_dir)
    require_reference(plan, out_dir / "mission.kmz")
    require_geodetic(plan.waypoints, out_dir / "mission.kmz")
    written: list[Path] = []
    for stem, waypoints in _mission_stems(plan):
        written.append(dji_wpml.write_dji_kmz(plan, out_dir / f"{stem}.kmz", waypoints))
        written.append(qgc.write_qgc_plan(plan, out_dir / f"{stem}.plan", waypoints, log_warnings=False))
        written += litchi.write_litchi_csv(plan, out_dir / f"{stem}.csv", waypoints, log_warnings=False)
    written.append(geojson.write_geojson(plan, out_dir / "mission.geojson"))
    _remove_stale_battery_files(out_dir, set(written))
    return written
