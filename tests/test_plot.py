"""plan.png: the picture is written quickly, and the coverage it shows is geometrically right."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from flightplan.plan import Waypoint
from flightplan.plot import region_coverage, viewing_directions, visible_counts, write_plan_png
from geometry import imaging
from geometry.camera import Camera
from geometry.structures import round_normal, round_point
from tests.fixtures import SCENES
from tests.test_export import REFERENCE, ring_plan


def _png_size(path: Path) -> tuple[int, int]:
    image = imread(path)
    return image.shape[1], image.shape[0]


def test_viewing_directions_follow_our_angle_conventions() -> None:
    east = Waypoint(id=1, x=0, y=0, z=0, heading_deg=90.0, gimbal_pitch_deg=0.0, shots=1)
    down = Waypoint(id=2, x=0, y=0, z=0, heading_deg=0.0, gimbal_pitch_deg=-90.0, shots=1)
    north_tilted = Waypoint(id=3, x=0, y=0, z=0, heading_deg=0.0, gimbal_pitch_deg=-30.0, shots=1)
    forward, right, up = viewing_directions([east, down, north_tilted])
    assert forward[0] == pytest.approx([1, 0, 0], abs=1e-12) and right[0] == pytest.approx([0, -1, 0], abs=1e-12)
    assert up[0] == pytest.approx([0, 0, 1], abs=1e-12)
    assert forward[1] == pytest.approx([0, 0, -1], abs=1e-12)
    assert forward[2] == pytest.approx([0, math.cos(math.radians(30)), -0.5], abs=1e-12)
    assert up[2][2] > 0  # image "up" stays skywards when the gimbal looks down


def test_visible_arc_matches_the_exact_circle_formula() -> None:
    """A camera at standoff s from a cylinder sees exactly +-theta of arc (geometry.circle_coverage_half_angle_rad)."""
    plan = ring_plan(reference=REFERENCE)
    spec_radius, standoff, camera = 2.0, 1.0, plan.camera
    from geometry.specs import CylinderSpec

    spec = CylinderSpec(type="cylinder", height_m=10.0, base_radius_m=spec_radius)
    wp = Waypoint(id=1, x=0.0, y=spec_radius + standoff, z=5.0, heading_deg=180.0, gimbal_pitch_deg=0.0, shots=1)
    azimuth = np.linspace(-60.0, 60.0, 24001)
    points = round_point(spec, azimuth, np.full_like(azimuth, 5.0))
    seen = visible_counts(points, round_normal(spec, azimuth), [wp], camera) > 0
    half_deg = math.degrees(imaging.circle_coverage_half_angle_rad(spec_radius, standoff, camera.half_fov_x_rad))
    assert azimuth[seen].max() == pytest.approx(half_deg, abs=0.01)
    assert azimuth[seen].min() == pytest.approx(-half_deg, abs=0.01)
    back = round_point(spec, np.array([180.0]), np.array([5.0]))
    assert visible_counts(back, round_normal(spec, np.array([180.0])), [wp], camera)[0] == 0  # far side
    # Vertically: the frame spans +-footprint_h / 2 on the nearest surface line.
    half_h = camera.sensor_height_mm * standoff / camera.focal_mm / 2.0
    heights = np.array([5.0 + 0.99 * half_h, 5.0 + 1.01 * half_h])
    line = round_point(spec, np.zeros(2), heights)
    assert visible_counts(line, round_normal(spec, np.zeros(2)), [wp], camera).tolist() == [1, 0]


def _brute_force_counts(points: np.ndarray, normals: np.ndarray, waypoints: list[Waypoint],
                        camera: Camera) -> np.ndarray:
    """The visibility test written plainly, one camera at a time, without the tile culling."""
    forward, right, up = viewing_directions(waypoints)
    tan_x, tan_y = math.tan(camera.half_fov_x_rad), math.tan(camera.half_fov_y_rad)
    counts = np.zeros(len(points), dtype=int)
    for k, wp in enumerate(waypoints):
        d = points - np.array([wp.x, wp.y, wp.z])
        z, x, y = d @ forward[k], d @ right[k], d @ up[k]
        counts += (z > 1e-6) & (np.abs(x) <= z * tan_x) & (np.abs(y) <= z * tan_y) & (np.sum(d * normals, 1) < 0)
    return counts


@pytest.mark.parametrize("name", ["tower_section.yaml", "pier_face.yaml"])
def test_tile_culling_changes_no_count(name: str) -> None:
    from flightplan.planner import make_plan
    from flightplan.plot import coverage_grid
    from flightplan.spec import load_inspection_spec

    plan = make_plan(load_inspection_spec(SCENES / name), name)
    counts, grid = coverage_grid(plan)
    shooting = [wp for wp in plan.waypoints if wp.shots > 0]
    expected = _brute_force_counts(grid.points, grid.normals, shooting, plan.camera).reshape(grid.shape)
    assert np.array_equal(counts, expected)
    assert counts.max() > 1 and (counts == 0).any()  # a real map: overlaps and uncovered margins


def test_tower_section_plan_png_and_full_coverage(tmp_path: Path) -> None:
    from flightplan.planner import make_plan
    from flightplan.spec import load_inspection_spec

    plan = make_plan(load_inspection_spec(SCENES / "tower_section.yaml"), "tower_section.yaml")
    path = write_plan_png(plan, tmp_path / "plan.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _png_size(path) == (1500, 650)
    coverage = region_coverage(plan)
    assert coverage["seen_2"] == 1.0  # every point of the region is in at least two images (SfM needs two)


def test_pier_plan_png(tmp_path: Path) -> None:
    from flightplan.planner import make_plan
    from flightplan.spec import load_inspection_spec

    plan = make_plan(load_inspection_spec(SCENES / "pier_face.yaml"), "pier_face.yaml")
    assert _png_size(write_plan_png(plan, tmp_path / "plan.png")) == (1500, 650)
    assert region_coverage(plan)["seen_1"] == 1.0


def test_coverage_sees_a_missing_column() -> None:
    """Dropping a whole column of stops on a sparse ring leaves surface unseen, and the map says so."""
    plan = ring_plan(columns=8, rows=3, reference=REFERENCE, radius=3.0, standoff=0.8)
    plan.region = {"height_m": [1.0, 2.6]}
    full = region_coverage(plan)["seen_1"]
    holed = replace(plan, waypoints=[wp for wp in plan.waypoints if wp.column != 2])
    assert region_coverage(holed)["seen_1"] < full - 0.03


def test_plan_png_with_1000_waypoints(tmp_path: Path) -> None:
    """A 1000-waypoint plan renders (its time, goal under 2 s, is measured by tests/benchmarks/bench_plan.py)."""
    plan = ring_plan(columns=40, rows=25, burst=3, reference=REFERENCE, radius=4.0, batteries=3, transit_every=0)
    assert len(plan.waypoints) == 1000
    write_plan_png(plan, tmp_path / "plan.png")
    assert _png_size(tmp_path / "plan.png") == (1500, 650)
