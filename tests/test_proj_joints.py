"""The joint filter: a long straight level line on the tower is a joint; a crack along it is not, nor is a
straight level crack that a camera sees end."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import open3d as o3d
import pycolmap
import pytest

from geometry.specs import BoxSpec, CylinderSpec
from geometry.structures import face_point
from projection.joints import ImageLines, JointFilter, ends_in_view, is_joint
from projection.raycast import MeshCaster, PosedCamera
from tests.test_proj_raycast import look_at

TOWER = CylinderSpec(type="cylinder", base_radius_m=1.75, height_m=3.0)
LIMITS = JointFilter(min_length_m=0.1, max_rms_m=0.001)


def ring(azimuth0: float, azimuth1: float, heights: np.ndarray) -> np.ndarray:
    azimuth = np.radians(np.linspace(azimuth0, azimuth1, len(heights)))
    return np.stack([1.75 * np.sin(azimuth), 1.75 * np.cos(azimuth), heights], axis=1)


def test_a_level_ring_segment_is_a_joint():
    # A horizontal joint is a circle in 3D: straight only once the surface is unrolled.
    assert is_joint(ring(10, 40, np.full(200, 1.5)), TOWER, LIMITS)


def test_the_example_crack_along_the_joint_is_not():
    # Crack B of tower_section.yaml: (25 deg, 1.52 m) -> (32, 1.55) -> (40, 1.53).
    heights = np.concatenate([np.linspace(1.52, 1.55, 100), np.linspace(1.55, 1.53, 100)])
    azimuths = np.concatenate([np.linspace(25, 32, 100), np.linspace(32, 40, 100)])
    points = np.stack([1.75 * np.sin(np.radians(azimuths)), 1.75 * np.cos(np.radians(azimuths)), heights], axis=1)
    assert not is_joint(points, TOWER, LIMITS)


def test_a_level_line_round_a_pier_corner_is_a_joint_and_a_crack_beside_it_is_not():
    """Across the north and west faces of a turned box, a joint is two lines at a right angle in 3D."""
    pier = BoxSpec(type="box", width_m=1.3, depth_m=1.1, height_m=6.0, rotation_deg=42.0)
    u = np.linspace(0.0, 1.0, 150)
    joint = np.concatenate([face_point(pier, "north", 0.3 + u, 3.127), face_point(pier, "west", u * 0.6, 3.127)])
    assert is_joint(joint, pier, LIMITS)
    # Its length is the 1.6 m round the corner (in the plane of its points it was 1.1 m: too short here).
    assert is_joint(joint, pier, JointFilter(min_length_m=1.55, max_rms_m=0.001))
    # Unrotated, on the east face, a joint runs along y; the mesh scatters it more in depth than in height.
    square = pier.model_copy(update={"rotation_deg": 0.0})
    scatter = np.random.default_rng(3).normal(0.0, [0.001, 0.0, 0.0003], (len(u), 3))
    assert is_joint(face_point(square, "east", u, 3.127) + scatter, square, LIMITS)
    crack = joint.copy()
    crack[:, 2] -= 0.012 + 0.006 * np.sin(np.linspace(0.0, 3.0 * np.pi, len(crack)))  # wandering 1-2 cm below
    assert not is_joint(crack, pier, LIMITS)


def test_short_or_sloping_or_crooked_lines_are_not_joints():
    assert not is_joint(ring(10, 12, np.full(50, 1.5)), TOWER, LIMITS)  # 6 cm: too short
    assert not is_joint(ring(10, 40, np.linspace(1.4, 1.6, 200)), TOWER, LIMITS)  # 21 deg slope
    wobble = 1.5 + 0.004 * np.sin(np.linspace(0, 12 * np.pi, 200))
    assert not is_joint(ring(10, 40, wobble), TOWER, LIMITS)  # crooked by ~3 mm RMS


def test_a_straight_level_line_that_ends_in_view_is_a_crack_and_one_running_through_a_joint():
    """A camera 2 m off the tower at azimuth 25 deg sees about 1.6 m of it. A level line 0.3 m long in the
    middle of its frame ends where the camera sees concrete beyond it: a crack. A level line running
    from azimuth -40 to 90 deg leaves the frame at both ends: nothing says it is not a joint."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=1.75, height=3.0, resolution=2000, split=4)
    mesh.translate([0.0, 0.0, 1.5])
    caster = MeshCaster(np.asarray(mesh.vertices), np.asarray(mesh.triangles))
    azimuth = np.radians(25.0)
    centre = np.array([3.75 * np.sin(azimuth), 3.75 * np.cos(azimuth), 1.5])
    camera = pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[800.0, 800.0, 320.0, 240.0])
    views = {"front": PosedCamera(camera, look_at(centre, np.array([0.0, 0.0, 1.5])))}
    limits = JointFilter(min_length_m=0.1, max_rms_m=0.001, probe_m=0.02, surface_tolerance_m=0.005)
    short = ring(20, 30, np.full(100, 1.45))
    through = ring(-40, 90, np.full(1000, 1.45))
    assert is_joint(short, TOWER, limits) and is_joint(through, TOWER, limits)
    assert ends_in_view(short, views, caster, limits)
    assert not ends_in_view(through, views, caster, limits)
    # One end seen is enough: a line that comes in from beyond the frame and stops inside it is a crack.
    assert ends_in_view(ring(-40, 20, np.full(500, 1.45)), views, caster, limits)
    assert not ends_in_view(short, views, caster, JointFilter(min_length_m=0.1, max_rms_m=0.001))  # probes off
    # Where the segmentation cut a line out beyond the ends (the rest of the joint), the line runs on.
    pixels, inside = views["front"].in_frame(through)
    lines = {"front": ImageLines(pixels[inside], np.full(int(inside.sum()), 5.0))}
    assert not ends_in_view(short, views, caster, limits, lines=lines)
    elsewhere = {"front": ImageLines(pixels[inside] + [0.0, 40.0], np.full(int(inside.sum()), 5.0))}
    assert ends_in_view(short, views, caster, limits, lines=elsewhere)


def test_a_joint_that_runs_to_a_pier_corner_does_not_end_where_the_mesh_runs_on_past_it():
    """The Poisson mesh runs on past a pier's edge by about 2 cm; a probe beyond the corner met that lip.

    An unrotated 1.3 m pier's north face, its mesh 3 cm wider than the face on each side, seen square-on
    from 2.5 m: a joint from corner to corner runs round them; a level line that stops 0.3 m short of
    the west corner ends in view.
    """
    pier = BoxSpec(type="box", width_m=1.3, depth_m=1.1, height_m=6.0)
    half_w, face_y = 0.65 + 0.03, 0.55
    vertices = np.array([[-half_w, face_y, 2.0], [half_w, face_y, 2.0], [half_w, face_y, 4.0], [-half_w, face_y, 4.0]])
    caster = MeshCaster(vertices, np.array([[0, 1, 2], [0, 2, 3]]))
    camera = pycolmap.Camera(model="PINHOLE", width=1000, height=750, params=[700.0, 700.0, 500.0, 375.0])
    centre = np.array([0.0, 3.05, 3.0])
    views = {"front": PosedCamera(camera, look_at(centre, np.array([0.0, face_y, 3.0])))}
    limits = JointFilter(min_length_m=0.1, max_rms_m=0.001, probe_m=0.022, surface_tolerance_m=0.0055,
                         edge_band_m=0.025)
    corner_to_corner = face_point(pier, "north", np.linspace(0.005, 1.295, 300), 3.1)
    short_of_west = face_point(pier, "north", np.linspace(0.005, 1.0, 300), 3.1)
    assert ends_in_view(corner_to_corner, views, caster, limits)  # without the design: the lip is seen
    assert not ends_in_view(corner_to_corner, views, caster, limits, pier)
    assert ends_in_view(short_of_west, views, caster, limits, pier)
    # Within the segmentation's border nothing is seen: the line's end is 402 px from the frame's right
    # edge, its probes 6 and 12 px beyond; a border of 420 px hides them, one of 300 px does not.
    assert views["front"].in_frame(short_of_west[-1:])[0][0, 0] == pytest.approx(598.0, abs=1.0)
    assert not ends_in_view(short_of_west, views, caster, replace(limits, frame_margin_px=420.0), pier)
    assert ends_in_view(short_of_west, views, caster, replace(limits, frame_margin_px=300.0), pier)
