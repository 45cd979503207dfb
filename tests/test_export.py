"""Mission exporters: every file is read back with a plain parser and checked against the plan."""

from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from flightplan.export import mission_warnings, write_missions
from flightplan.export.common import home_geodetic
from flightplan.export.dji_wpml import kmz_bytes, write_dji_kmz
from flightplan.export.geojson import write_geojson
from flightplan.export.litchi import HEADER, shot_actions, write_litchi_csv
from flightplan.export.qgc import build_qgc_plan, write_qgc_plan
from flightplan.plan import DerivedFigures, Plan, Waypoint
from geometry.camera import PRESETS
from geometry.geodesy import enu_to_wgs84
from tests.fixtures import SCENES

NS = {"kml": "http://www.opengis.net/kml/2.2", "wpml": "http://www.dji.com/wpmz/1.0.2"}
REFERENCE = {"lat": 47.37, "lon": 8.54, "alt_m": 410.0}
# The Litchi Mission Hub header, written out here independently of the exporter's list.
LITCHI_HEADER = (
    "latitude,longitude,altitude(m),heading(deg),curvesize(m),rotationdir,gimbalmode,gimbalpitchangle,"
    + ",".join(f"actiontype{i},actionparam{i}" for i in range(1, 16))
    + ",altitudemode,speed(m/s),poi_latitude,poi_longitude,poi_altitude(m),poi_altitudemode,"
    "photo_timeinterval,photo_distinterval"
)


def ring_plan(columns: int = 4, rows: int = 3, burst: int = 3, batteries: int = 1, reference: dict | None = None,
              radius: float = 2.0, standoff: float = 1.0, transit_every: int = 0, hover_s: float = 1.5,
              interval_s: float = 0.5, home: tuple[float, float, float] = (0.0, -5.0, 0.0)) -> Plan:
    """A plan built by hand: columns of stops around a cylinder (serpentine), optional transit points.

    Waypoints get lat/lon/alt through geometry.geodesy when there is a reference, as the
    planner does. ``batteries`` cuts the route into equal consecutive parts.
    """
    waypoints: list[Waypoint] = []
    for column in range(columns):
        azimuth = 360.0 * column / columns + 7.5
        heights = [1.0 + 0.8 * row for row in range(rows)]
        for row, height in enumerate(heights if column % 2 == 0 else heights[::-1]):
            if transit_every and len(waypoints) % transit_every == transit_every - 1:
                waypoints.append(_waypoint(len(waypoints) + 1, azimuth - 5.0, height, radius + 2 * standoff,
                                           0, "transit"))
            waypoints.append(_waypoint(len(waypoints) + 1, azimuth, height, radius + standoff, burst, "stop",
                                       column=column, row=row, pitch=-3.0 * row, radius=radius))
    per_battery = math.ceil(len(waypoints) / batteries)
    for index, wp in enumerate(waypoints):
        wp.battery = index // per_battery + 1
    if reference is not None:
        geodetic = enu_to_wgs84(reference, np.array([[wp.x, wp.y, wp.z] for wp in waypoints]))
        for wp, (lat, lon, alt) in zip(waypoints, geodetic, strict=True):
            wp.lat, wp.lon, wp.alt_m = float(lat), float(lon), float(alt)
    structure: dict = {"type": "cylinder", "height_m": 4.0 + 0.8 * rows, "base_radius_m": radius, "keep_out": []}
    if reference is not None:
        structure["reference"] = dict(reference)
    camera = PRESETS["dji_mavic3"]
    footprint = [camera.sensor_width_mm * standoff / camera.focal_mm,
                 camera.sensor_height_mm * standoff / camera.focal_mm]
    return Plan(
        structure=structure, camera=camera,
        derived=DerivedFigures(standoff_m=standoff, gsd_mm=1.0, footprint_m=footprint, stops=columns * rows,
                               images=columns * rows * burst, batteries=batteries, flight_time_s=100.0),
        waypoints=waypoints,
        mission={"speed_m_s": 1.5, "hover_s": hover_s, "burst": burst, "shot_interval_s": interval_s,
                 "max_alt_agl_m": 120.0},
        home_m=list(home),
    )


def _waypoint(wid: int, azimuth: float, height: float, distance: float, shots: int, kind: str,
              column: int | None = None, row: int | None = None, pitch: float = 0.0,
              radius: float | None = None) -> Waypoint:
    a = math.radians(azimuth)
    target = None if radius is None else [radius * math.sin(a), radius * math.cos(a), height]
    return Waypoint(id=wid, x=distance * math.sin(a), y=distance * math.cos(a), z=height,
                    heading_deg=(azimuth + 180.0) % 360.0, gimbal_pitch_deg=pitch, shots=shots, kind=kind,
                    column=column, row=row, target=target)


def _heights_above_home(plan: Plan, waypoints: list[Waypoint]) -> list[float]:
    home_alt = home_geodetic(plan)[2]
    return [wp.alt_m - home_alt for wp in waypoints]


def _read_kmz(path: Path) -> tuple[ET.Element, ET.Element]:
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == ["wpmz/template.kml", "wpmz/waylines.wpml"]
        return (ET.fromstring(archive.read("wpmz/template.kml")), ET.fromstring(archive.read("wpmz/waylines.wpml")))


def _actions(placemark: ET.Element) -> list[tuple[str, ET.Element]]:
    return [(action.findtext("wpml:actionActuatorFunc", namespaces=NS), action.find("wpml:actionActuatorFuncParam", NS))
            for action in placemark.findall("wpml:actionGroup/wpml:action", NS)]


def test_dji_kmz_round_trip(tmp_path: Path) -> None:
    plan = ring_plan(reference=REFERENCE, transit_every=5)
    path = write_dji_kmz(plan, tmp_path / "mission.kmz")
    template, waylines = _read_kmz(path)
    folder = waylines.find("kml:Document/kml:Folder", NS)
    assert folder.findtext("wpml:executeHeightMode", namespaces=NS) == "relativeToStartPoint"
    placemarks = folder.findall("kml:Placemark", NS)
    assert len(placemarks) == len(plan.waypoints)
    heights = _heights_above_home(plan, plan.waypoints)
    for index, (placemark, wp, height) in enumerate(zip(placemarks, plan.waypoints, heights, strict=True)):
        lon, lat = (float(v) for v in placemark.findtext("kml:Point/kml:coordinates", namespaces=NS).split(","))
        assert lon == pytest.approx(wp.lon, abs=1e-7) and lat == pytest.approx(wp.lat, abs=1e-7)
        assert int(placemark.findtext("wpml:index", namespaces=NS)) == index
        execute = float(placemark.findtext("wpml:executeHeight", namespaces=NS))
        assert execute == pytest.approx(height, abs=1e-5)
        assert execute == pytest.approx(wp.z - plan.home_m[2], abs=1e-3)  # the ENU height, independently
        heading = placemark.find("wpml:waypointHeadingParam", NS)
        assert heading.findtext("wpml:waypointHeadingMode", namespaces=NS) == "smoothTransition"
        angle = int(heading.findtext("wpml:waypointHeadingAngle", namespaces=NS))
        assert -180 <= angle <= 180
        assert abs((angle - wp.heading_deg + 180.0) % 360.0 - 180.0) <= 0.5
        actions = _actions(placemark)
        assert [name for name, _ in actions].count("takePhoto") == wp.shots
        if wp.shots == 0:
            assert actions == []
            continue
        assert placemark.findtext("wpml:actionGroup/wpml:actionGroupStartIndex", namespaces=NS) == str(index)
        name, params = actions[0]
        assert name == "gimbalRotate"
        assert float(params.findtext("wpml:gimbalPitchRotateAngle", namespaces=NS)) == pytest.approx(
            wp.gimbal_pitch_deg, abs=1e-6)
        assert params.findtext("wpml:gimbalRotateMode", namespaces=NS) == "absoluteAngle"
        hovers = [float(p.findtext("wpml:hoverTime", namespaces=NS)) for n, p in actions if n == "hover"]
        assert hovers == [1.5] + [0.5] * wp.shots  # settle, then one interval per shot
    template_folder = template.find("kml:Document/kml:Folder", NS)
    assert template_folder.findtext("wpml:waylineCoordinateSysParam/wpml:heightMode",
                                    namespaces=NS) == "relativeToStartPoint"
    template_marks = template_folder.findall("kml:Placemark", NS)
    assert len(template_marks) == len(plan.waypoints)
    for placemark, wp, height in zip(template_marks, plan.waypoints, heights, strict=True):
        assert float(placemark.findtext("wpml:ellipsoidHeight", namespaces=NS)) == pytest.approx(wp.alt_m, abs=1e-5)
        assert float(placemark.findtext("wpml:height", namespaces=NS)) == pytest.approx(height, abs=1e-5)
        assert float(placemark.findtext("wpml:gimbalPitchAngle", namespaces=NS)) == pytest.approx(
            wp.gimbal_pitch_deg, abs=1e-6)
    group_ids = [int(g.text) for g in waylines.iter(f"{{{NS['wpml']}}}actionGroupId")]
    assert group_ids == list(range(sum(1 for wp in plan.waypoints if wp.shots)))


def test_dji_kmz_is_deterministic() -> None:
    plan = ring_plan(reference=REFERENCE)
    assert kmz_bytes(plan) == kmz_bytes(plan)


def _nav_items(document: dict) -> list[dict]:
    return [item for item in document["mission"]["items"] if item["command"] == 16]


def test_qgc_plan_round_trip(tmp_path: Path) -> None:
    reference = REFERENCE | {"geoid_height_m": 48.2}
    plan = ring_plan(reference=reference, transit_every=4, burst=2)
    document = json.loads(write_qgc_plan(plan, tmp_path / "mission.plan").read_text())
    assert document["fileType"] == "Plan" and document["version"] == 1
    mission = document["mission"]
    assert mission["version"] == 2 and mission["globalPlanAltitudeMode"] == 1
    items = mission["items"]
    assert all(item["type"] == "SimpleItem" for item in items)
    assert [item["doJumpId"] for item in items] == list(range(1, len(items) + 1))
    assert items[0]["command"] == 22  # take-off over home
    navs = _nav_items(document)
    assert len(navs) == len(plan.waypoints)
    for item, wp, height in zip(navs, plan.waypoints, _heights_above_home(plan, plan.waypoints), strict=True):
        hold, _, _, yaw, lat, lon, alt = item["params"]
        assert item["frame"] == 3 and item["AltitudeMode"] == 1
        assert lat == pytest.approx(wp.lat, abs=1e-7) and lon == pytest.approx(wp.lon, abs=1e-7)
        assert alt == pytest.approx(height, abs=1e-6) and item["Altitude"] == alt
        assert yaw == pytest.approx(wp.heading_deg % 360.0, abs=1e-9)
        assert hold == (1.5 if wp.shots else 0.0)
        position = items.index(item)
        if wp.shots:
            gimbal, capture, delay = items[position - 1], items[position + 1], items[position + 2]
            assert gimbal["command"] == 1000 and gimbal["params"][0] == pytest.approx(wp.gimbal_pitch_deg)
            assert capture["command"] == 2000 and capture["params"][2] == wp.shots
            assert capture["params"][1] == 0.5
            assert delay["command"] == 93 and delay["params"][0] == pytest.approx(wp.shots * 0.5)
        elif position + 1 < len(items):
            assert items[position + 1]["command"] in (16, 1000)  # a transit point neither shoots nor waits
    captured = sum(item["params"][2] for item in items if item["command"] == 2000)
    assert captured == sum(wp.shots for wp in plan.waypoints)
    lat, lon, alt = mission["plannedHomePosition"]
    home = home_geodetic(plan)
    assert (lat, lon) == pytest.approx(home[:2], abs=1e-9)
    assert alt == pytest.approx(REFERENCE["alt_m"] + plan.home_m[2] - 48.2, abs=1e-3)  # AMSL = h - N
    assert build_qgc_plan(plan)[1] == []


def test_qgc_without_geoid_warns_and_keeps_ellipsoidal() -> None:
    plan = ring_plan(reference=REFERENCE)
    document, warnings = build_qgc_plan(plan)
    assert document["mission"]["plannedHomePosition"][2] == pytest.approx(REFERENCE["alt_m"], abs=1e-3)
    assert len(warnings) == 1 and "ellipsoidal" in warnings[0] and "geoid_height_m" in warnings[0]
    assert warnings[0] in mission_warnings(plan)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as handle:
        assert handle.readline().strip() == LITCHI_HEADER
        handle.seek(0)
        return list(csv.DictReader(handle))


def test_litchi_round_trip(tmp_path: Path) -> None:
    plan = ring_plan(reference=REFERENCE, transit_every=5, burst=3)
    paths = write_litchi_csv(plan, tmp_path / "mission.csv")
    assert paths == [tmp_path / "mission.csv"]
    assert ",".join(HEADER) == LITCHI_HEADER
    rows = _read_csv(paths[0])
    assert len(rows) == len(plan.waypoints)
    for row, wp, height in zip(rows, plan.waypoints, _heights_above_home(plan, plan.waypoints), strict=True):
        assert float(row["latitude"]) == pytest.approx(wp.lat, abs=1e-7)
        assert float(row["longitude"]) == pytest.approx(wp.lon, abs=1e-7)
        assert float(row["altitude(m)"]) == pytest.approx(height, abs=1e-3)
        assert row["altitudemode"] == "0"  # above take-off
        assert float(row["heading(deg)"]) == pytest.approx(wp.heading_deg % 360.0, abs=1e-3)
        assert row["gimbalmode"] == "2" and float(row["gimbalpitchangle"]) == pytest.approx(wp.gimbal_pitch_deg)
        actions = [(int(row[f"actiontype{i}"]), int(row[f"actionparam{i}"])) for i in range(1, 16)]
        used = [action for action in actions if action[0] != -1]
        assert sum(1 for kind, _ in used if kind == 1) == wp.shots
        if wp.shots:
            # stay 1.5 s, then photo / stay 0.5 s / photo / stay 0.5 s / photo
            assert used == [(0, 1500), (1, 0), (0, 500), (1, 0), (0, 500), (1, 0)]
        assert float(row["speed(m/s)"]) == 1.5
    # The ring's columns go round clockwise (heading +90 deg at each column change): turn clockwise.
    forwards = ring_plan(reference=REFERENCE)
    assert _column_turns(forwards, _read_csv(write_litchi_csv(forwards, tmp_path / "forwards.csv")[0])) == {"0"}
    backwards = ring_plan(reference=REFERENCE)
    backwards.waypoints.reverse()  # now each column change is a 90 deg turn anticlockwise
    assert _column_turns(backwards, _read_csv(write_litchi_csv(backwards, tmp_path / "reversed.csv")[0])) == {"1"}


def _column_turns(plan: Plan, rows: list[dict[str, str]]) -> set[str]:
    """The ``rotationdir`` values where the route changes column (the heading changes there)."""
    pairs = pairwise(plan.waypoints)
    return {row["rotationdir"] for (prev, wp), row in zip(pairs, rows[1:], strict=True) if prev.column != wp.column}


def test_litchi_splits_past_99_waypoints(tmp_path: Path) -> None:
    plan = ring_plan(columns=25, rows=10, burst=1, reference=REFERENCE)  # 250 waypoints
    paths = write_litchi_csv(plan, tmp_path / "mission.csv")
    assert [p.name for p in paths] == ["mission_01.csv", "mission_02.csv", "mission_03.csv"]
    parts = [_read_csv(p) for p in paths]
    assert all(2 <= len(part) <= 99 for part in parts)
    latitudes = [float(row["latitude"]) for part in parts for row in part]
    assert latitudes == pytest.approx([wp.lat for wp in plan.waypoints], abs=1e-7)  # order kept, none lost
    assert not (tmp_path / "mission.csv").exists()
    small = ring_plan(columns=3, rows=3, reference=REFERENCE)
    assert write_litchi_csv(small, tmp_path / "mission.csv") == [tmp_path / "mission.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mission.csv"]  # the numbered files of the old plan went


def test_litchi_100_waypoints_give_two_even_files(tmp_path: Path) -> None:
    plan = ring_plan(columns=10, rows=10, burst=1, reference=REFERENCE)
    paths = write_litchi_csv(plan, tmp_path / "mission.csv")
    assert [len(_read_csv(p)) for p in paths] == [50, 50]  # never a one-waypoint tail mission


def test_litchi_burst_must_fit_15_slots() -> None:
    actions, warnings = shot_actions(7, 1.0, 0.5)
    assert len(actions) == 14 and warnings == []
    actions, warnings = shot_actions(8, 1.0, 0.5)  # 1 + 8 + 7 = 16 slots: stays between shots dropped
    assert actions == [(0, 1000)] + [(1, 0)] * 8 and "dropped" in warnings[0]
    assert shot_actions(15, 0.0, 0.0)[0] == [(1, 0)] * 15
    with pytest.raises(UserError, match="15 action slots"):
        shot_actions(15, 1.0, 0.5)


def test_geojson_round_trip(tmp_path: Path) -> None:
    plan = ring_plan(reference=REFERENCE, transit_every=5, batteries=2)
    document = json.loads(write_geojson(plan, tmp_path / "mission.geojson").read_text())
    assert document["type"] == "FeatureCollection"
    lines = [f for f in document["features"] if f["geometry"]["type"] == "LineString"]
    points = [f for f in document["features"] if f["geometry"]["type"] == "Point"]
    assert len(lines) == 1 and len(points) == len(plan.waypoints)
    route = lines[0]["geometry"]["coordinates"]
    for position, feature, wp in zip(route, points, plan.waypoints, strict=True):
        lon, lat, alt = feature["geometry"]["coordinates"]  # RFC 7946: lon, lat, ellipsoidal height
        assert (lon, lat) == pytest.approx((wp.lon, wp.lat), abs=1e-9) and alt == pytest.approx(wp.alt_m, abs=1e-6)
        assert position == feature["geometry"]["coordinates"]
        props = feature["properties"]
        assert (props["id"], props["kind"], props["shots"], props["battery"]) == (wp.id, wp.kind, wp.shots, wp.battery)
        assert props["heading_deg"] == wp.heading_deg and props["gimbal_pitch_deg"] == wp.gimbal_pitch_deg


@pytest.mark.parametrize("writer", [
    lambda plan, out: write_dji_kmz(plan, out / "mission.kmz"),
    lambda plan, out: write_qgc_plan(plan, out / "mission.plan"),
    lambda plan, out: write_litchi_csv(plan, out / "mission.csv"),
    lambda plan, out: write_geojson(plan, out / "mission.geojson"),
    write_missions,
])
def test_no_reference_is_a_user_error(tmp_path: Path, writer: Callable[[Plan, Path], object]) -> None:
    plan = ring_plan(reference=None)
    with pytest.raises(UserError, match="structure.reference is needed for mission files"):
        writer(plan, tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_write_missions_per_battery(tmp_path: Path) -> None:
    plan = ring_plan(columns=6, rows=4, reference=REFERENCE, batteries=3)
    written = write_missions(plan, tmp_path)
    names = sorted(p.name for p in written)
    expected = ["mission.csv", "mission.geojson", "mission.kmz", "mission.plan"]
    expected += [f"mission_b{n}.{ext}" for n in (1, 2, 3) for ext in ("csv", "kmz", "plan")]
    assert names == sorted(expected) and sorted(p.name for p in tmp_path.iterdir()) == sorted(expected)
    for number in (1, 2, 3):
        battery = plan.battery_waypoints(number)
        _, waylines = _read_kmz(tmp_path / f"mission_b{number}.kmz")
        marks = waylines.findall("kml:Document/kml:Folder/kml:Placemark", NS)
        assert len(marks) == len(battery)
        heights = [float(m.findtext("wpml:executeHeight", namespaces=NS)) for m in marks]
        assert heights == pytest.approx(_heights_above_home(plan, battery), abs=1e-5)  # same take-off point
        navs = _nav_items(json.loads((tmp_path / f"mission_b{number}.plan").read_text()))
        assert [item["params"][4] for item in navs] == pytest.approx([wp.lat for wp in battery], abs=1e-9)
        assert len(_read_csv(tmp_path / f"mission_b{number}.csv")) == len(battery)
    # Replanned on one battery: the per-battery files of the old plan must not linger.
    write_missions(ring_plan(columns=6, rows=4, reference=REFERENCE), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mission.csv", "mission.geojson", "mission.kmz",
                                                          "mission.plan"]


def test_planner_tower_section_exports(tmp_path: Path) -> None:
    from flightplan.planner import make_plan
    from flightplan.spec import load_inspection_spec

    plan = make_plan(load_inspection_spec(SCENES / "tower_section.yaml"), "tower_section.yaml")
    written = write_missions(plan, tmp_path)
    assert {p.name for p in written} >= {"mission.kmz", "mission.plan", "mission.csv", "mission.geojson"}
    _, waylines = _read_kmz(tmp_path / "mission.kmz")
    marks = waylines.findall("kml:Document/kml:Folder/kml:Placemark", NS)
    assert len(marks) == len(plan.waypoints)
    photos = sum(1 for m in marks for name, _ in _actions(m) if name == "takePhoto")
    assert photos == plan.derived.images
    heights = np.array([float(m.findtext("wpml:executeHeight", namespaces=NS)) for m in marks])
    assert heights == pytest.approx([wp.z - plan.home_m[2] for wp in plan.waypoints], abs=1e-3)
    document = json.loads((tmp_path / "mission.plan").read_text())
    assert sum(i["params"][2] for i in document["mission"]["items"] if i["command"] == 2000) == plan.derived.images
    rows = _read_csv(tmp_path / "mission.csv")
    assert sum(1 for row in rows for i in range(1, 16) if row[f"actiontype{i}"] == "1") == plan.derived.images
