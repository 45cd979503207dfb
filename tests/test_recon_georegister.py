"""Georegistration math against known similarities with noise and outliers (no images needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from geometry.specs import BoxSpec, CylinderSpec
from geometry.structures import face_point
from reconstruction.georegister import ControlPoint, GeoOptions, georegister
from reconstruction.shapefit import fit_structure
from reconstruction.similarity import Similarity, bootstrap_spread, ransac_similarity, rotation_angle_deg, umeyama

TOWER = CylinderSpec(type="cylinder", base_radius_m=1.75, height_m=3.0)
# The model -> ENU similarity of an SfM run: arbitrary scale, rotation and offset.
TRUE = Similarity(0.37, Rotation.from_rotvec([0.4, -1.1, 2.0]).as_matrix(), np.array([3.0, -1.0, 7.0]))


def tower_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres of a 5 x 5 grid 0.7 m off a 60-degree, 1.2 m tall section, and surface points."""
    az, h = np.meshgrid(np.radians(np.linspace(5, 55, 5)), np.linspace(1.0, 2.0, 5))
    cams = np.stack([2.45 * np.sin(az.ravel()), 2.45 * np.cos(az.ravel()), h.ravel()], axis=1)
    paz, ph = np.radians(rng.uniform(0, 60, 3000)), rng.uniform(0.9, 2.1, 3000)
    points = np.stack([1.75 * np.sin(paz), 1.75 * np.cos(paz), ph], axis=1)
    return cams, points


def to_model(world: np.ndarray) -> np.ndarray:
    return TRUE.inverse().apply(world)


def errors(found: Similarity, cams: np.ndarray) -> tuple[float, float, float]:
    """Scale error (relative), rotation error (deg) and worst camera centre error (m) of a found transform."""
    scale = found.scale / TRUE.scale - 1.0
    rotation = rotation_angle_deg(found.rotation @ TRUE.rotation.T)
    centre = float(np.max(np.linalg.norm(found.apply(to_model(cams)) - cams, axis=1)))
    return scale, rotation, centre


def test_umeyama_recovers_an_exact_similarity():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(10, 3))
    found = umeyama(to_model(points), points)
    assert found.scale == pytest.approx(TRUE.scale, rel=1e-12)
    assert np.allclose(found.apply(to_model(points)), points, atol=1e-12)
    assert np.allclose(found.inverse().then(found).matrix(), Similarity.identity().matrix(), atol=1e-12)


def test_ransac_lists_the_outliers_and_ignores_them():
    rng = np.random.default_rng(1)
    cams, _ = tower_scene(rng)
    gps = cams + rng.normal(0, 0.02, cams.shape)
    gps[[3, 11, 17]] += np.array([[1.5, 0, 0], [0, -2.0, 0.5], [0, 0, 3.0]])
    fit = ransac_similarity(to_model(cams), gps, threshold_m=0.07)
    assert sorted(np.flatnonzero(~fit.inliers)) == [3, 11, 17]
    scale, rotation, centre = errors(fit.transform, cams)
    assert abs(scale) < 0.02 and centre < 0.05


def test_gps_alone_is_not_metric_and_its_prediction_covers_the_truth():
    """FINDINGS.md: RTK GPS alone over this section gives ~0.2-1.4 % scale errors; the prediction must say so."""
    rng = np.random.default_rng(2)
    cams, points = tower_scene(rng)
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    covered, trials = 0, 20
    for trial in range(trials):
        gps = cams + rng.normal(0, 0.02, cams.shape)
        result = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                             to_model(points), options=GeoOptions(gps_sigma_m=0.02, seed=trial))
        assert result.method == "gps" and not result.metric
        scale, _, _ = errors(result.transform, cams)
        covered += abs(scale) <= 2.0 * result.scale_uncertainty
    assert covered >= 0.8 * trials  # a 2-sigma band covers ~95 % when the prediction is right


def test_plain_gps_is_never_metric():
    rng = np.random.default_rng(3)
    cams, points = tower_scene(rng)
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    gps = cams + rng.normal(0, 2.0, cams.shape)
    result = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                         to_model(points))
    assert not result.metric and result.scale_uncertainty > 0.003
    assert "above" in result.reason


def test_design_radius_makes_the_tower_metric():
    rng = np.random.default_rng(4)
    cams, points = tower_scene(rng)
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    gps = cams + rng.normal(0, 0.02, cams.shape)
    noisy_points = points + rng.normal(0, 0.001, points.shape)
    noisy_points[:100] += rng.normal(0, 0.3, (100, 3))  # mismatched points off the surface
    result = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                         to_model(noisy_points), structure=TOWER, options=GeoOptions(gps_sigma_m=0.02))
    scale, rotation, centre = errors(result.transform, cams)
    assert result.method == "gps+structure" and result.metric
    assert abs(scale) < 0.003 and rotation < 0.3 and centre < 0.03
    assert result.scale_uncertainty < 0.003
    assert result.to_stats()["structure_fit"]["type"] == "cylinder"


def test_control_points_tighten_the_scale():
    rng = np.random.default_rng(5)
    cams, points = tower_scene(rng)
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    gps = cams + rng.normal(0, 0.02, cams.shape)
    gcp_world = points[:4] + np.array([0.0, 0.0, 0.0])
    control = [ControlPoint(f"gcp{k}", w + rng.normal(0, 0.003, 3), to_model(w)) for k, w in enumerate(gcp_world)]
    plain = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                        to_model(points), options=GeoOptions(gps_sigma_m=0.02))
    tight = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                        to_model(points), control=control, options=GeoOptions(gps_sigma_m=0.02, gcp_sigma_m=0.003))
    assert tight.method == "gps+gcp"
    assert tight.scale_uncertainty < plain.scale_uncertainty / 2
    assert abs(errors(tight.transform, cams)[0]) < 3 * tight.scale_uncertainty
    assert tight.gcp_residual_rms_m < 0.01


def test_box_pier_faces_fix_scale_and_yaw():
    rng = np.random.default_rng(6)
    pier = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=4.0, rotation_deg=15.0)
    u, h = rng.uniform(0, 2.0, 2000), rng.uniform(0.5, 3.5, 2000)
    points = np.concatenate([face_point(pier, "north", u, h), face_point(pier, "south", u, h),
                             face_point(pier, "east", u[:1000] * 0.6, h[:1000])])
    cams = np.concatenate([face_point(pier, "north", u[:15], h[:15]) + [0, 1.5, 0],
                           face_point(pier, "south", u[15:30], h[15:30]) - [0, 1.5, 0]])
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    gps = cams + rng.normal(0, 0.02, cams.shape)
    result = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                         to_model(points + rng.normal(0, 0.001, points.shape)), structure=pier,
                         options=GeoOptions(gps_sigma_m=0.02))
    scale, rotation, centre = errors(result.transform, cams)
    assert abs(scale) < 0.002 and rotation < 0.2 and centre < 0.03


def test_too_few_positions_is_reported_not_raised():
    result = georegister({"a.jpg": np.zeros(3)}, {"a.jpg": np.ones(3)}, np.zeros((0, 3)))
    assert result.method == "none" and not result.metric and "needs 3" in result.reason


def test_bootstrap_spread_matches_the_analytic_scale_sigma():
    """For isotropic noise sigma on n points at spread D, Var(scale) ~ sigma^2 / sum |x - mean|^2."""
    rng = np.random.default_rng(7)
    source = rng.normal(size=(40, 3))
    target = source + rng.normal(0, 0.01, source.shape)
    predicted, _ = bootstrap_spread(source, target, 0.01, samples=400)
    analytic = 0.01 / math.sqrt(np.sum((source - source.mean(axis=0)) ** 2))
    assert predicted == pytest.approx(analytic, rel=0.25)


def test_one_pier_face_keeps_the_gps_scale_and_says_it_is_not_metric():
    """One face fixes neither the scale nor the roll nor the position along it: those stay the GPS's.

    Fitted as a box's distance field with soft-L1 on every residual, the points' own scatter
    (smaller when the model shrinks) and a few hundred mismatched points overruled the priors: the
    model came out 30 times too small, or turned by 2-6 degrees about the face's normal.
    """
    rng = np.random.default_rng(7)
    pier = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=4.0)
    points = face_point(pier, "south", rng.uniform(0, 1.2, 3000), rng.uniform(0.5, 2.5, 3000))
    points += rng.normal(0, 0.0005, points.shape)
    points[:200] += rng.normal(0, 0.3, (200, 3))  # mismatches, some of them just past the face's west edge
    grid_u, grid_h = np.meshgrid(np.linspace(0.2, 1.0, 6), np.linspace(0.6, 2.4, 8))
    cams = face_point(pier, "south", grid_u.ravel(), grid_h.ravel()) - [0, 0.8, 0]
    names = [f"img{i:02d}.jpg" for i in range(len(cams))]
    gps = cams + rng.normal(0, 0.035, cams.shape)
    result = georegister(dict(zip(names, to_model(cams), strict=True)), dict(zip(names, gps, strict=True)),
                         to_model(points), structure=pier)
    scale, rotation, centre = errors(result.transform, cams)
    assert abs(scale) < 2.0 * result.scale_uncertainty and result.scale_uncertainty > 0.003
    assert not result.metric
    assert rotation < 0.3 and centre < 0.04


def test_a_structure_fit_starts_from_a_loose_gps_alignment():
    """Points 25 cm off the design surface (a short flight's GPS): the fit still finds the surface.

    A fixed 8 cm cut at the start kept no point at all here, and the fit crashed on an empty set.
    """
    rng = np.random.default_rng(8)
    _, points = tower_scene(rng)
    fit = fit_structure(TOWER, points + np.array([0.25, -0.1, 0.0]), prior_scale_sigma=0.01, prior_tilt_sigma_deg=1.0)
    assert fit.inliers > 0.9 * len(points)
    assert np.allclose(fit.correction.apply(points + np.array([0.25, -0.1, 0.0])), points, atol=2e-3)
    box = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=4.0)
    none = fit_structure(box, rng.normal(0, 0.01, (10, 3)), prior_scale_sigma=0.01, prior_tilt_sigma_deg=1.0)
    assert none.inliers == 0 and none.scale_sigma == 0.01  # no face seen: the GPS alignment stands


def test_a_turn_of_the_gps_fit_does_not_slide_a_pier_face_along_itself():
    """The GPS fit's turn error swings the face about the fixes; the fit turns it back about them.

    One face, 1.2 m in front of the cameras, the GPS alignment turned 1.3 degrees about the fixes'
    centroid (a random scene's GPS turn uncertainty). Turned back about the points' own centroid,
    the face lands on its plane but 2.7 cm along it, where no point can tell (the random box scenes'
    cracks were found 1-2 cm off); about the fixes' centroid, where the GPS put it.
    """
    rng = np.random.default_rng(9)
    pier = BoxSpec(type="box", width_m=2.0, depth_m=1.2, height_m=4.0, rotation_deg=18.0)
    points = face_point(pier, "north", rng.uniform(0.4, 1.6, 3000), rng.uniform(1.5, 2.5, 3000))
    grid_u, grid_h = np.meshgrid(np.linspace(0.5, 1.5, 5), np.linspace(1.6, 2.4, 4))
    middle = face_point(pier, "north", np.array([1.0]), np.array([2.0]))[0] * [1.0, 1.0, 0.0]
    normal = middle / np.linalg.norm(middle)  # outward: from the axis through the face's middle
    cams = face_point(pier, "north", grid_u.ravel(), grid_h.ravel()) + 1.2 * normal
    centroid = cams.mean(axis=0)
    swing = Rotation.from_rotvec([0.0, 0.0, math.radians(1.3)]).as_matrix()
    aligned = (points - centroid) @ swing.T + centroid + rng.normal(0, 0.0005, points.shape)
    about_fixes = fit_structure(pier, aligned, 0.01, 1.3, prior_position_sigma_m=0.004, pivot=centroid)
    about_points = fit_structure(pier, aligned, 0.01, 1.3, prior_position_sigma_m=0.004)
    assert np.median(np.linalg.norm(about_fixes.correction.apply(aligned) - points, axis=1)) < 0.003
    assert np.median(np.linalg.norm(about_points.correction.apply(aligned) - points, axis=1)) > 0.015
