"""Imaging geometry against seed 002's figures and independent numeric checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geometry import imaging
from geometry.camera import PRESETS

SEED = PRESETS["seed002_apsc_85mm"]


def test_seed002_gsd_and_footprint_at_2m():
    gsd = imaging.gsd_mm(SEED.pitch_x_mm, 2.0, SEED.focal_mm)
    assert gsd == pytest.approx(0.1013, rel=0.002)
    assert imaging.footprint_m(SEED.sensor_width_mm, 2.0, SEED.focal_mm) == pytest.approx(0.553, abs=5e-4)
    assert imaging.footprint_m(SEED.sensor_height_mm, 2.0, SEED.focal_mm) == pytest.approx(0.367, abs=5e-4)


def test_gsd_matches_pinhole_projection_of_neighbouring_pixels():
    # Independent check: back-project two adjacent pixel centres through K onto a plane 2 m away.
    k_inv = np.linalg.inv(np.array([[SEED.fx_px, 0, SEED.width_px / 2], [0, SEED.fy_px, SEED.height_px / 2],
                                    [0, 0, 1.0]]))
    rays = (k_inv @ np.array([[1000.5, 1001.5], [800.5, 800.5], [1.0, 1.0]])).T
    points = rays / rays[:, 2:3] * 2.0
    spacing_mm = np.linalg.norm(points[1] - points[0]) * 1000
    assert imaging.gsd_mm(SEED.pitch_x_mm, 2.0, SEED.focal_mm) == pytest.approx(spacing_mm, rel=1e-9)
    corners = (k_inv @ np.array([[0, SEED.width_px], [0, 0], [1.0, 1.0]])).T * 2.0
    assert imaging.footprint_m(SEED.sensor_width_mm, 2.0, SEED.focal_mm) == pytest.approx(
        corners[1, 0] - corners[0, 0], rel=1e-9)


def test_standoff_for_crack_inverts_gsd():
    standoff = imaging.standoff_for_crack_m(0.2, 2.0, SEED.pitch_x_mm, SEED.focal_mm)
    assert imaging.gsd_mm(SEED.pitch_x_mm, standoff, SEED.focal_mm) == pytest.approx(0.1, rel=1e-12)
    assert standoff == pytest.approx(1.974, abs=1e-3)


def _sampled_half_angle(radius: float, standoff: float, half_fov: float) -> float:
    """Brute force: the largest central angle whose surface point is visible inside the image.

    Sample the circle finely, keep points in front of the camera, inside the horizontal
    field of view and not hidden (facing the camera), and take the largest angle.
    """
    camera = np.array([0.0, radius + standoff])
    angles = np.linspace(0, math.pi / 2, 2_000_001)
    points = np.stack([radius * np.sin(angles), radius * np.cos(angles)], axis=1)
    to_point = points - camera
    off_axis = np.abs(np.arctan2(to_point[:, 0], -to_point[:, 1]))
    facing = np.einsum("ij,ij->i", points / radius, -to_point) > 0
    visible = (off_axis <= half_fov) & facing
    return float(angles[visible].max())


@pytest.mark.parametrize(("radius", "standoff", "half_fov"),
                         [(1.75, 2.0, SEED.half_fov_x_rad), (3.0, 1.0, 0.6), (0.5, 3.0, 0.4)])
def test_circle_coverage_matches_sampling(radius, standoff, half_fov):
    exact = imaging.circle_coverage_half_angle_rad(radius, standoff, half_fov)
    assert exact == pytest.approx(_sampled_half_angle(radius, standoff, half_fov), abs=2e-6)


def test_seed002_rotation_step_exact_and_flat():
    step = imaging.rotation_step_deg(1.75, 2.0, SEED.half_fov_x_rad, 0.5)
    flat = imaging.flat_rotation_step_deg(imaging.footprint_m(SEED.sensor_width_mm, 2.0, SEED.focal_mm), 1.75, 0.5)
    assert step == pytest.approx(9.19, abs=0.02)
    assert flat == pytest.approx(9.05, abs=0.02)


def test_frustum_pitch_is_normal_to_surface():
    beta = imaging.cone_half_angle_rad(3.0, 1.5, 60.0)
    pitch = math.radians(imaging.normal_gimbal_pitch_deg(beta))
    optical_axis = np.array([-math.cos(pitch), math.sin(pitch)])  # (radial, up), looking inwards
    generator = np.array([1.5 - 3.0, 60.0])
    assert np.dot(optical_axis, generator / np.linalg.norm(generator)) == pytest.approx(0.0, abs=1e-12)
    assert pitch < 0


def test_meusnier_radius_matches_numeric_curvature():
    # Intersect the cone with the plane spanned by the normal and the horizontal tangent at a point,
    # then measure the curvature of that curve by fitting a circle through three close points.
    r0, r1, height = 3.0, 1.5, 60.0
    beta = imaging.cone_half_angle_rad(r0, r1, height)
    h = 20.0
    radius_at = lambda z: r0 + (r1 - r0) * z / height  # noqa: E731
    point = np.array([0.0, radius_at(h), h])
    normal = np.array([0.0, math.cos(beta), math.sin(beta)])
    tangent = np.array([1.0, 0.0, 0.0])

    def on_surface(s: float) -> np.ndarray:
        # Walk s along the tangent, then move along -normal until the cone is hit (bisection).
        lo, hi = -0.5, 0.5
        for _ in range(200):
            mid = (lo + hi) / 2
            q = point + s * tangent - mid * normal
            if math.hypot(q[0], q[1]) - radius_at(q[2]) > 0:
                lo = mid
            else:
                hi = mid
        return point + s * tangent - lo * normal

    a, b, c = (on_surface(s) for s in (-1e-3, 0.0, 1e-3))
    ab, bc, ca = np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)
    area = np.linalg.norm(np.cross(b - a, c - a)) / 2
    circumradius = ab * bc * ca / (4 * area)
    assert imaging.circumferential_radius_of_curvature_m(radius_at(h), beta) == pytest.approx(circumradius, rel=1e-4)


def test_count_steps_places_stops_at_both_ends():
    assert imaging.count_steps(1.2, 0.6) == 3
    assert imaging.count_steps(1.21, 0.6) == 4
    assert imaging.count_steps(0.0, 0.6) == 1
