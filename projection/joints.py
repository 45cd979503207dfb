"""Joints and formwork lines are not cracks: long, straight, level (or plumb) lines on the surface.

Seed 002 removes them in the image with a least-squares line filter on the grid; what
slips through (a joint band the CNN marks in pieces) is caught here in 3D, where a
precast segment joint is recognisable for what it is: in the unrolled surface (arc
length around a round structure, distance along a face of a box) it is a straight,
horizontal or vertical line, far longer than it is crooked. A crack that runs along a
joint (the example scene's crack B) wanders off that line by far more than the tolerance,
so it survives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import radius_at

StructureSpec = CylinderSpec | FrustumSpec | BoxSpec


@dataclass(frozen=True)
class JointFilter:
    """Thresholds in metres and degrees (the stage sets them from the GSD)."""

    min_length_m: float
    max_rms_m: float
    max_angle_deg: float = 3.0


def unrolled(structure: StructureSpec | None, points: np.ndarray) -> np.ndarray:
    """(n, 2) surface coordinates in metres: (arc length, height) on a round structure, else a best-fit plane."""
    if isinstance(structure, CylinderSpec | FrustumSpec):
        azimuth = np.unwrap(np.arctan2(points[:, 0], points[:, 1]))
        return np.stack([azimuth * radius_at(structure, points[:, 2]), points[:, 2]], axis=1)
    centred = points - points.mean(axis=0)
    # In the plane of the points, keep the height as the second axis so level lines stay level.
    normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    horizontal = np.cross([0.0, 0.0, 1.0], normal)
    if np.linalg.norm(horizontal) < 1e-9:  # a horizontal surface: any in-plane axes do
        horizontal = np.array([1.0, 0.0, 0.0])
    horizontal /= np.linalg.norm(horizontal)
    return np.stack([centred @ horizontal, centred[:, 2]], axis=1)


def is_joint(points: np.ndarray, structure: StructureSpec | None, limits: JointFilter) -> bool:
    """True when the points form a long straight line within ``max_angle_deg`` of level or plumb."""
    if len(points) < 3:
        return False
    flat = unrolled(structure, points)
    centred = flat - flat.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    along = centred @ vt[0]
    length = float(along.max() - along.min())
    rms = float(singular[1] / math.sqrt(len(points)))
    from_level = math.degrees(math.atan2(abs(vt[0, 1]), abs(vt[0, 0])))
    aligned = min(from_level, 90.0 - from_level) <= limits.max_angle_deg
    return length >= limits.min_length_m and rms <= limits.max_rms_m and aligned
