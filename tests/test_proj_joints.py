"""The joint filter: a long straight level line on the tower is a joint; a crack along it is not, nor is a
straight level crack that a camera sees end."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pycolmap

from geometry.specs import CylinderSpec
from projection.joints import JointFilter, ends_in_view, is_joint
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
