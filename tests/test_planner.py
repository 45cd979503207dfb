"""Route planning: counts against hand calculations, clearance, keep-outs, batteries, ceiling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.errors import UserError
from flightplan.clearance import leg_samples, obstacles_for
from flightplan.planner import make_plan
from flightplan.spec import InspectionSpec, load_inspection_spec
from geometry import imaging
from tests.fixtures import SCENES


def spec(**sections) -> InspectionSpec:
    return InspectionSpec.model_validate(sections)


def tall_tower(**mission) -> InspectionSpec:
    return spec(structure={"type": "cylinder", "base_radius_m": 1.75, "height_m": 130.0},
                camera="seed002_apsc_85mm",
                mission={"standoff_m": 2.0, "overlap": 0.5, "vertical_overlap": 0.5, "allow_above_ceiling": True,
                         **mission})


def test_130m_cylinder_counts_match_hand_calculation():
    plan = make_plan(tall_tower())
    d = plan.derived
    # Hand calculation: footprint 15.6 mm x 2 m / 85 mm = 0.36706 m; 50 % -> 0.18353 m vertical step;
    # 130 m / 0.18353 = 708.3 -> 709 intervals, 710 rows. Exact step 9.1929 deg -> ceil(360 / 9.1929) = 40
    # columns closing the ring (9 deg apart). Stops 40 x 710 = 28,400; 3 shots each = 85,200 images.
    assert d.columns == 40
    assert d.rows == 710
    assert d.stops == 28_400
    assert d.images == 85_200
    assert d.column_spacing == pytest.approx(9.0)
    assert d.vertical_step_m == pytest.approx(130.0 / 709)
    assert d.overlap["horizontal_achieved"] >= 0.5
    assert d.overlap["vertical_achieved"] >= 0.5
    assert any("ceiling" in w for w in plan.warnings)


def test_vertical_scheme_alternates_up_and_down_and_heads_to_axis():
    plan = make_plan(load_inspection_spec(SCENES / "tower_section.yaml"))
    stops = [wp for wp in plan.waypoints if wp.shots > 0]
    first_column = [wp for wp in stops if wp.column == 0]
    second_column = [wp for wp in stops if wp.column == 1]
    assert [wp.row for wp in first_column] == sorted(wp.row for wp in first_column)
    assert [wp.row for wp in second_column] == sorted((wp.row for wp in second_column), reverse=True)
    for wp in stops:
        to_axis = math.degrees(math.atan2(-wp.x, -wp.y)) % 360
        assert wp.heading_deg == pytest.approx(to_axis, abs=1e-6)
        assert math.hypot(wp.x, wp.y) == pytest.approx(1.75 + 0.7, abs=1e-9)
    assert plan.derived.images == plan.derived.stops * 3


def test_circumferential_scheme_flies_rows():
    section = load_inspection_spec(SCENES / "tower_section.yaml")
    plan = make_plan(section.model_copy(update={"mission": section.mission.model_copy(
        update={"scheme": "circumferential"})}))
    rows = [wp.row for wp in plan.waypoints if wp.shots > 0]
    columns = plan.derived.columns
    assert rows == sorted(rows)
    assert len(rows) == columns * plan.derived.rows


def _route_clearances(plan, structure_spec) -> np.ndarray:
    points = np.array([[wp.x, wp.y, wp.z] for wp in plan.waypoints])
    samples, _ = leg_samples(points[:-1], points[1:])
    structure = obstacles_for(structure_spec, [], 0.5)[0]
    return structure.clearance(samples)


def test_route_keeps_minimum_standoff_on_big_circumferential_steps():
    # Few, wide columns: straight chords between them would cut inside the safe distance.
    tower = spec(structure={"type": "cylinder", "base_radius_m": 1.0, "height_m": 10.0},
                 camera={"sensor_width_mm": 17.3, "sensor_height_mm": 13.0, "width_px": 5280, "height_px": 3956,
                         "focal_mm": 6.0},
                 mission={"standoff_m": 0.8, "overlap": 0.1, "scheme": "circumferential", "burst": 1,
                          "min_standoff_m": 0.6},
                 region={"height_m": [2.0, 3.0]})
    plan = make_plan(tower)
    assert plan.derived.transit_points > 0
    assert _route_clearances(plan, tower.structure).min() >= 0.6 - 1e-3


def test_box_pier_strips_and_corner_shots():
    pier = load_inspection_spec(SCENES / "pier_face.yaml")
    plan = make_plan(pier)
    d = plan.derived
    corners = [wp for wp in plan.waypoints if wp.kind == "corner"]
    # South then east are adjacent: five corner columns between them, every 15 degrees round the edge.
    assert d.corner_columns == 5
    assert len(corners) == 5 * d.rows
    # Footprint 6.17 mm x 0.8 m / 4.5 mm = 1.0969 m; 40 % of it = 0.4388 m per strip:
    # south (2.0 m) -> ceil(4.56) + 1 = 6 columns, east (1.2 m) -> ceil(2.73) + 1 = 4 columns, + 5 corner.
    assert d.columns == 6 + 4 + 5
    south = [wp for wp in plan.waypoints if wp.kind == "stop" and wp.y < -0.6]
    assert south and all(wp.heading_deg == pytest.approx(0.0) for wp in south)
    east = [wp for wp in plan.waypoints if wp.kind == "stop" and wp.x > 1.0]
    assert east and all(wp.heading_deg == pytest.approx(270.0) for wp in east)
    assert sorted({round(wp.heading_deg, 6) for wp in corners}) == [285.0, 300.0, 315.0, 330.0, 345.0]
    edge = np.array([1.0, -0.6])  # the south-east edge
    assert all(math.hypot(wp.x - edge[0], wp.y - edge[1]) == pytest.approx(0.8) for wp in corners)
    assert _route_clearances(plan, pier.structure).min() >= 0.5 - 1e-3


@pytest.mark.parametrize(("step_deg", "headings"), [(30.0, [300.0, 330.0]), (45.0, [315.0]), (90.0, []),
                                                   (40.0, [300.0, 330.0])])  # at most 40: three 30-degree turns
def test_corner_step_sets_the_corner_columns(step_deg, headings):
    pier = load_inspection_spec(SCENES / "pier_face.yaml")
    plan = make_plan(pier.model_copy(update={"mission": pier.mission.model_copy(update={"corner_step_deg": step_deg})}))
    corners = [wp for wp in plan.waypoints if wp.kind == "corner"]
    assert sorted({round(wp.heading_deg, 6) for wp in corners}) == headings
    assert plan.derived.corner_columns == len(headings)


def test_rotated_box_faces_turn_with_the_pier():
    pier = spec(structure={"type": "box", "width_m": 2.0, "depth_m": 1.2, "height_m": 4.0, "rotation_deg": 90},
                camera="dji_mavic3", mission={"standoff_m": 1.5}, region={"faces": ["north"], "height_m": [1, 3]})
    plan = make_plan(pier)
    # The pier's north face looks east after a 90 degree clockwise turn: the camera looks west.
    assert all(wp.heading_deg == pytest.approx(270.0) for wp in plan.waypoints)
    assert all(wp.x == pytest.approx(0.6 + 1.5) for wp in plan.waypoints)


def test_frustum_pitch_and_binding_section():
    frustum = spec(structure={"type": "frustum", "base_radius_m": 3.0, "top_radius_m": 1.5, "height_m": 60.0},
                   camera="dji_mavic3", mission={"standoff_m": 2.0, "overlap": 0.6},
                   region={"height_m": [10.0, 50.0]})
    plan = make_plan(frustum)
    beta = math.degrees(math.atan2(1.5, 60.0))
    assert all(wp.gimbal_pitch_deg == pytest.approx(-beta) for wp in plan.waypoints if wp.shots)
    # The step is computed on the widest section in the region (h = 10 m: r = 2.75 m), with the radius of
    # curvature seen along the normal, so it is the smallest step and holds higher up too.
    camera = frustum.camera_model()
    widest = imaging.rotation_step_deg(2.75 / math.cos(math.radians(beta)), 2.0, camera.half_fov_x_rad, 0.6)
    narrowest = imaging.rotation_step_deg(1.75 / math.cos(math.radians(beta)), 2.0, camera.half_fov_x_rad, 0.6)
    assert plan.derived.rotation_step_deg == pytest.approx(widest, rel=1e-12)
    assert widest < narrowest


def test_keep_out_is_never_entered():
    tower = spec(structure={"type": "cylinder", "base_radius_m": 1.75, "height_m": 20.0,
                            "keep_out": [{"type": "sphere", "centre_m": [0.0, 2.4, 10.0], "radius_m": 1.0}]},
                 camera="dji_mavic3", mission={"standoff_m": 1.5, "burst": 1},
                 region={"azimuth_deg": [0, 60], "height_m": [5.0, 15.0]})
    plan = make_plan(tower)
    assert any("keep-out" in w for w in plan.warnings)
    points = np.array([[wp.x, wp.y, wp.z] for wp in plan.waypoints])
    samples, _ = leg_samples(points[:-1], points[1:])
    distance = np.linalg.norm(samples - np.array([0.0, 2.4, 10.0]), axis=1)
    assert distance.min() >= 1.0 + 0.5 - 1e-3
    assert plan.derived.transit_points > 0


def test_batteries_fit_usable_endurance():
    plan = make_plan(tall_tower(battery_min=40.0, battery_reserve=0.25))
    usable = 40 * 60 * 0.75
    parts = plan.derived.battery_plan
    assert plan.derived.batteries == len(parts) > 1
    assert all(part["flight_time_s"] <= usable for part in parts)
    assert sum(part["flight_time_s"] for part in parts) == pytest.approx(plan.derived.flight_time_s)
    numbers = [wp.battery for wp in plan.waypoints]
    assert numbers == sorted(numbers) and set(numbers) == set(range(1, len(parts) + 1))


def test_ceiling_is_an_error_unless_allowed():
    with pytest.raises(UserError, match="max_alt_agl_m"):
        make_plan(tall_tower(allow_above_ceiling=False))


def test_standoff_under_safe_minimum_is_an_error():
    with pytest.raises(UserError, match="min_standoff_m"):
        make_plan(tall_tower(standoff_m=0.3))


def test_standoff_from_crack_width():
    plan = make_plan(tall_tower(standoff_m=None, min_crack_width_mm=0.2, pixels_across_crack=2))
    assert plan.derived.gsd_mm == pytest.approx(0.1, rel=1e-9)


def test_georeferenced_waypoints_round_trip_to_enu():
    from geometry.geodesy import wgs84_to_enu

    plan = make_plan(load_inspection_spec(SCENES / "tower_section.yaml"))
    geo = np.array([[wp.lat, wp.lon, wp.alt_m] for wp in plan.waypoints])
    enu = wgs84_to_enu(plan.reference, geo)
    assert np.abs(enu - np.array([[wp.x, wp.y, wp.z] for wp in plan.waypoints])).max() < 1e-6


def test_every_battery_starts_above_home_on_a_clear_leg():
    tower = spec(structure={"type": "cylinder", "base_radius_m": 2.0, "height_m": 30.0},
                 camera="dji_mavic3", mission={"standoff_m": 1.0, "battery_min": 6.0, "burst": 1})
    plan = make_plan(tower)
    assert plan.derived.batteries > 2
    home = np.array(plan.home_m)
    for battery in range(1, plan.derived.batteries + 1):
        share = plan.battery_waypoints(battery)
        assert np.hypot(share[0].x - home[0], share[0].y - home[1]) < 1e-9 or battery == 1
        points = np.array([[wp.x, wp.y, wp.z] for wp in share])
        samples, _ = leg_samples(points[:-1], points[1:])
        assert obstacles_for(tower.structure, [], 0.5)[0].clearance(samples).min() >= 0.5 - 1e-3
    assert [wp.id for wp in plan.waypoints] == list(range(1, len(plan.waypoints) + 1))
