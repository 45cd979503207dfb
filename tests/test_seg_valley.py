"""The two-sided valley test: a crack is darker than the surface on both sides, a silhouette step on one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from segmentation.valley import drop_steps, valley_symmetry

SIZE = (200, 240)


def curved_line(gray: np.ndarray, value: float, thickness: int) -> np.ndarray:
    """Draw a gently curved dark line into ``gray``; return its mask."""
    mask = np.zeros(gray.shape, np.uint8)
    rows = np.arange(20, 180)
    cols = (60 + 12 * np.sin(rows / 25.0)).astype(np.int32)
    cv2.polylines(mask, [np.stack([cols, rows], axis=1)], False, 1, thickness)
    gray[mask > 0] = value
    return mask > 0


def test_a_crack_in_one_surface_is_a_valley_and_stays():
    rng = np.random.default_rng(0)
    gray = np.full(SIZE, 0.6) + rng.normal(0, 0.01, SIZE)
    mask = curved_line(gray, 0.3, 3)
    symmetry = valley_symmetry(gray, mask)
    assert list(symmetry) == [1] and symmetry[1] > 0.8
    kept, dropped = drop_steps(gray, mask, 0.5)
    assert dropped == 0 and np.array_equal(kept, mask)


def test_a_crack_across_shading_is_still_a_valley():
    """Sides at 0.5 and 0.7 round a 0.2 crack: rises 0.3 and 0.5, symmetry 0.6."""
    gray = np.where(np.arange(SIZE[1])[None, :] < 62, 0.5, 0.7) * np.ones(SIZE)
    mask = np.zeros(SIZE, bool)
    mask[20:180, 61:64] = True
    gray[mask] = 0.2
    assert valley_symmetry(gray, mask)[1] == pytest.approx(0.6, abs=0.05)
    assert drop_steps(gray, mask, 0.5)[1] == 0


def test_a_silhouette_seam_against_dark_ground_is_a_step_and_goes():
    """Concrete (0.6) ends at column 120; beyond it dark ground (0.12), a 2 px seam (0.1) between."""
    rng = np.random.default_rng(1)
    gray = np.where(np.arange(SIZE[1])[None, :] < 120, 0.6, 0.12) + rng.normal(0, 0.01, SIZE)
    seam = np.zeros(SIZE, bool)
    seam[10:190, 119:122] = True
    gray[seam] = 0.1
    crack_mask = curved_line(gray, 0.3, 3)
    mask = seam | crack_mask
    symmetry = valley_symmetry(gray, mask)
    assert len(symmetry) == 2 and min(symmetry.values()) < 0.2 and max(symmetry.values()) > 0.8
    kept, dropped = drop_steps(gray, mask, 0.5)
    assert dropped == 1
    assert np.array_equal(kept, crack_mask)


def test_sides_outside_the_image_are_not_counted():
    """A crack along the image's edge has one side out of frame: those samples give no verdict, so it is kept."""
    gray = np.full(SIZE, 0.6)
    mask = np.zeros(SIZE, bool)
    mask[20:180, 0:2] = True
    gray[mask] = 0.3
    assert all(value >= 0.5 for value in valley_symmetry(gray, mask).values())
    assert drop_steps(gray, mask, 0.5)[1] == 0


def test_an_empty_mask_has_no_components():
    assert valley_symmetry(np.full(SIZE, 0.5), np.zeros(SIZE, bool)) == {}
