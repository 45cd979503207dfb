"""Rendering: exact crack coverage, rendered widths, mesh faceting, ray casting on the exact surface."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from flightplan.spec import CrackSpec, SurfaceSpec
from geometry.chart import chart_for
from geometry.mesh import structure_mesh
from geometry.optics import Intrinsics, pose_from_attitude
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from simulator.coverage import band_coverage
from simulator.cracks import build_crack
from simulator.render import CORE_REFLECTANCE, Renderer

PIER = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=3.0)
SURFACE = SurfaceSpec(seed=3, stains=0, formwork_m=None)


def test_coverage_matches_supersampling_to_a_sixteenth_pixel() -> None:
    rng = np.random.default_rng(1)
    n = 300
    d, width = rng.uniform(-1.5, 1.5, n), rng.uniform(0.02, 1.5, n)
    softness, g = 0.5 * width, rng.normal(0.0, 1.0, (n, 2))
    analytic = band_coverage(d, width, softness, g)
    # Brute force: 64 x 64 points per pixel and 16 points across the soft edge.
    s = (np.arange(64) + 0.5) / 64 - 0.5
    x, y = (a.ravel() for a in np.meshgrid(s, s))
    e = (np.arange(16) + 0.5) / 16 - 0.5
    offsets = d[:, None, None] + g[:, 0, None, None] * x[None, :, None] + g[:, 1, None, None] * y[None, :, None]
    brute = (np.abs(offsets + softness[:, None, None] * e[None, None, :]) < width[:, None, None] / 2).mean(axis=(1, 2))
    assert np.abs(analytic - brute).max() < 1.0 / 256


def _width_px(width_mm: float, gsd_mm: float, angle_deg: float) -> float:
    """Rendered width of a straight crack on the pier's south face, from the darkness integral across it."""
    # A frontal camera: GSD = pixel pitch x distance / focal, here with fx = 2000 px.
    fx = 2000.0
    distance = gsd_mm / 1000.0 * fx
    intr = Intrinsics(160, 120, fx, fx, 80.0, 60.0)
    pose = pose_from_attitude(np.array([0.0, -0.6 - distance, 1.5]), 0.0, 0.0)
    chart = chart_for(PIER)
    slope = math.tan(math.radians(angle_deg)) * 0.2
    # The south face's u runs west to east from its west edge, so the camera at x = 0 sees u = 1.
    crack = CrackSpec(id="W", points=[["south", 1.0 - 0.013 - slope, 1.3], ["south", 1.0 - 0.013 + slope, 1.7]],
                      width_mm=width_mm)
    area = (0.0, 10.0, 0.0, 3.0)
    with_crack = Renderer(PIER, SURFACE, [build_crack(crack, chart, 0)], area).render(intr, pose).radiance
    without = Renderer(PIER, SURFACE, [], area).render(intr, pose).radiance
    darkness = (1.0 - with_crack / without) / (1.0 - CORE_REFLECTANCE)
    rows = darkness[30:90]
    # Across a crack at angle a from the vertical, a row crosses it over width / cos(a).
    return float(rows.sum(axis=1).mean() * math.cos(math.radians(angle_deg)))


@pytest.mark.parametrize("angle_deg", [0.0, 7.0, 31.0])
def test_one_millimetre_crack_at_half_millimetre_gsd_is_two_pixels(angle_deg: float) -> None:
    assert _width_px(1.0, 0.5, angle_deg) == pytest.approx(2.0, rel=0.10)


def test_sub_pixel_crack_darkens_in_proportion_to_its_coverage() -> None:
    assert _width_px(0.1, 0.5, 3.0) == pytest.approx(0.2, rel=0.10)


@pytest.mark.parametrize("spec", [CylinderSpec(type="cylinder", base_radius_m=1.75, height_m=3.0),
                                  FrustumSpec(type="frustum", base_radius_m=2.5, top_radius_m=1.5, height_m=20.0)])
def test_round_mesh_faceting_stays_below_a_tenth_of_a_millimetre(spec) -> None:
    vertices, triangles, _ = structure_mesh(spec)
    centroids = vertices[triangles].mean(axis=1)
    # A side triangle's centroid is where a facet lies deepest inside the true surface (up to the sagitta).
    side = (centroids[:, 2] > 1e-9) & (centroids[:, 2] < spec.height_m - 1e-9)
    c = centroids[side]
    top = getattr(spec, "top_radius_m", spec.base_radius_m)
    true_radius = spec.base_radius_m + (top - spec.base_radius_m) * c[:, 2] / spec.height_m
    error = true_radius - np.hypot(c[:, 0], c[:, 1])
    assert error.max() < 1e-4 and error.min() > -1e-9


def test_hits_lie_on_the_exact_surface() -> None:
    spec = FrustumSpec(type="frustum", base_radius_m=1.8, top_radius_m=1.4, height_m=4.0)
    renderer = Renderer(spec, SURFACE, [], (0.0, 10.0, 0.0, 4.0))
    intr = Intrinsics(64, 48, 60.0, 60.0, 32.0, 24.0)
    centre = np.array([0.3, 3.0, 2.2])
    pose = pose_from_attitude(centre, 185.0, -4.0)
    img, dirs = renderer.surface_image(intr, pose)
    assert img.hit.all()

    def radial_gap(t: float, d: np.ndarray) -> float:
        p = centre + t * d
        return math.hypot(p[0], p[1]) - (1.8 - 0.1 * p[2])

    for row, col in [(0, 0), (24, 32), (47, 63), (10, 50)]:
        d = dirs[:, row, col].astype(float)
        t = brentq(radial_gap, 0.0, 2.0, args=(d,), xtol=1e-12)
        p = centre + t * d
        assert img.c2[row, col] == pytest.approx(p[2], abs=2e-6)
        assert img.c1[row, col] == pytest.approx(math.degrees(math.atan2(p[0], p[1])) % 360.0, abs=1e-4)
    # The centre pixel's footprint is about its distance over the focal length.
    assert img.footprint[24, 32] == pytest.approx((3.0 - 1.58) / 60.0, rel=0.05)
