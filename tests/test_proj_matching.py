"""projection.matching: ratio test, USAC homography and the overlap polygon on views warped by a known homography."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from projection import surf
from projection.matching import fit_homography, ratio_matches, warp_points
from tests.test_proj_surf import reference_image

# COLMAP pixel = OpenCV pixel + 0.5: H_colmap = S H_cv S^-1.
SHIFT = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
# The neighbour -> this homography of a camera that moved right, turned a little and leans back.
TRUE_H = np.array([[0.95, 0.06, -70.0], [-0.04, 1.02, 12.0], [2e-4, -1e-4, 1.0]])


def neighbour_and_this() -> tuple[np.ndarray, np.ndarray]:
    """The reference texture as the neighbour, and this image = the neighbour warped by TRUE_H (COLMAP)."""
    neighbour = reference_image()
    h_cv = np.linalg.inv(SHIFT) @ TRUE_H @ SHIFT
    this = cv2.warpPerspective(neighbour, h_cv, (neighbour.shape[1], neighbour.shape[0]), flags=cv2.INTER_LINEAR)
    return neighbour, this


def frame_corners(size: tuple[int, int]) -> np.ndarray:
    """The corners (4, 2) of a W x H image: [0, W] x [0, H]."""
    width, height = size
    return np.array([[0.0, 0.0], [width, 0.0], [width, height], [0.0, height]])


def corner_error(estimated: np.ndarray, size: tuple[int, int]) -> float:
    return float(np.abs(warp_points(estimated, frame_corners(size)) - warp_points(TRUE_H, frame_corners(size))).max())


@pytest.mark.parametrize("method", [cv2.USAC_MAGSAC, cv2.USAC_DEFAULT])
def test_the_homography_of_warped_views_is_recovered(method):
    neighbour, this = neighbour_and_this()
    a, b = surf.detect_and_describe(this), surf.detect_and_describe(neighbour)
    size = (neighbour.shape[1], neighbour.shape[0])
    matches = ratio_matches(a.descriptors, b.descriptors, mutual=True)
    fit = fit_homography(b.xy[matches[:, 1]], a.xy[matches[:, 0]], method=method)
    assert fit is not None and fit.count >= 100
    assert fit.inlier_ratio > 0.8 and fit.rms_px < 1.0
    assert corner_error(fit.matrix, size) < 0.5
    # Inliers really are correspondences of the known map.
    inliers = matches[fit.inliers]
    moved = warp_points(TRUE_H, b.xy[inliers[:, 1]])
    assert np.median(np.linalg.norm(moved - a.xy[inliers[:, 0]], axis=1)) < 1.0


def test_ratio_test_and_mutual_check():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 64)).astype(np.float32)
    # b: noisy copies of a's first 40 in shuffled order, 10 near-duplicates of b[0], and noise.
    order = rng.permutation(40)
    b = np.vstack([a[order] + 0.05 * rng.normal(size=(40, 64)), a[order[0]] + 0.06 * rng.normal(size=(10, 64)),
                   rng.normal(size=(30, 64))]).astype(np.float32)
    matches = ratio_matches(a, b, ratio=0.8)
    truth = {(int(order[k]), k) for k in range(40)}
    found = {tuple(m) for m in matches.tolist()}
    assert found <= truth and len(found) == 39  # a[order[0]] has 11 near-identical candidates: ambiguous
    assert ratio_matches(a, b, ratio=1.0, mutual=True).shape[0] <= ratio_matches(a, b, ratio=1.0).shape[0]
    assert ratio_matches(a[:0], b).shape == (0, 2) and ratio_matches(a, b[:1]).shape == (0, 2)


def test_too_few_matches_give_no_homography():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 100, (6, 2))
    assert fit_homography(xy, xy + 3.0) is None
    # Random pairs: no consistent homography.
    assert fit_homography(rng.uniform(0, 300, (40, 2)), rng.uniform(0, 300, (40, 2)), threshold_px=1.0) is None
    textureless = surf.detect_and_describe(np.full((80, 80), 100, np.uint8))
    assert len(ratio_matches(textureless.descriptors, textureless.descriptors)) == 0
