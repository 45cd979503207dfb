"""The joint filter: a long straight level line on the tower is a joint; a crack along it is not."""

from __future__ import annotations

import numpy as np

from geometry.specs import CylinderSpec
from projection.joints import JointFilter, is_joint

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
