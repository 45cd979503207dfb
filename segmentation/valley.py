"""A crack is a valley in one surface: dark against the concrete on both of its sides.

The refinement's darkness (black-hat) and the CNN also fire where the structure ends:
the silhouette of a pier's corner against dark ground, or the shadow seam along it, is a
thin dark line with concrete on one side only. Such a line is a step, not a valley, and
in 3D it lands on the mesh's rim (the simulated pier gave 36 false cracks along its two
vertical edges, precision 0.05). Across a crack, the gray rises from the crack to about
the same level on either side; across a step it rises on one side only.

The test, per mask component: at its skeleton pixels, the normal across the band is the
eigenvector of the most negative eigenvalue of the Hessian of the blurred mask (the
band is a ridge of the blurred mask); the gray is sampled on both sides at the local
half-width (distance transform) plus a margin. With ``rise_left``, ``rise_right`` the
gray above the centre's on the two sides, the symmetry is min / max of the two rises:
near 1 for a crack, near 0 for a step. A component whose median symmetry is below the
bound is dropped. Sides that fall outside the image are not counted.
"""

from __future__ import annotations

import cv2
import numpy as np

from segmentation.skeleton import thin

_MASK_BLUR_PX = 2.0
"""Blur of the mask before its Hessian: smooths the pixel staircase of a one- or two-pixel band."""
_GRAY_BLUR_PX = 1.0
"""Blur of the gray before sampling: single-pixel grain is not a side's level."""


def _across_normals(mask: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(n, 2) unit normals (d_col, d_row) across the band at the given pixels of ``mask``."""
    soft = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), _MASK_BLUR_PX)
    hxx = cv2.Sobel(soft, cv2.CV_32F, 2, 0, ksize=5)[rows, cols].astype(float)
    hyy = cv2.Sobel(soft, cv2.CV_32F, 0, 2, ksize=5)[rows, cols].astype(float)
    hxy = cv2.Sobel(soft, cv2.CV_32F, 1, 1, ksize=5)[rows, cols].astype(float)
    # Eigenvector of [[hxx, hxy], [hxy, hyy]] for its smaller eigenvalue: (hxy, lam - hxx), or
    # (lam - hyy, hxy) where that vanishes (hxy = 0 and lam = hxx: the normal is along y or x).
    lam = 0.5 * (hxx + hyy) - np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy ** 2)
    first = np.stack([hxy, lam - hxx], axis=1)
    second = np.stack([lam - hyy, hxy], axis=1)
    use_second = np.linalg.norm(first, axis=1) < np.linalg.norm(second, axis=1)
    normals = np.where(use_second[:, None], second, first)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def valley_symmetry(gray: np.ndarray, mask: np.ndarray, margin_px: float = 3.0) -> dict[int, float]:
    """Median two-sided symmetry (0 = a step, 1 = a valley) of each 8-connected component of ``mask``.

    Keys are the labels of ``cv2.connectedComponents(mask, connectivity=8)``; a component
    with no skeleton pixel whose two sides both lie inside the image gets no entry.
    """
    mask = mask.astype(bool)
    return _symmetry(gray, mask, cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[1], margin_px)


def _symmetry(gray: np.ndarray, mask: np.ndarray, labels: np.ndarray, margin_px: float) -> dict[int, float]:
    """:func:`valley_symmetry` of the components ``labels`` numbers (the caller's labelling of ``mask``)."""
    rows, cols = np.nonzero(thin(mask))
    if len(rows) == 0:
        return {}
    normals = _across_normals(mask, rows, cols)
    offset = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)[rows, cols] + margin_px
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), _GRAY_BLUR_PX)
    height, width = smooth.shape
    centre = smooth[rows, cols].astype(float)
    rises = []
    for sign in (1.0, -1.0):
        x = cols + sign * offset * normals[:, 0]
        y = rows + sign * offset * normals[:, 1]
        sample = cv2.remap(smooth, x.astype(np.float32)[None], y.astype(np.float32)[None], cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)[0].astype(float)
        inside = (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)
        rises.append(np.where(inside, np.maximum(sample - centre, 0.0), np.nan))
    low, high = np.fmin(*rises), np.fmax(*rises)
    symmetry = np.divide(low, high, out=np.zeros_like(low), where=high > 1e-6)
    symmetry[np.isnan(low) | np.isnan(high)] = np.nan
    known = ~np.isnan(symmetry) & (normals.any(axis=1))
    component = labels[rows, cols]
    return {int(k): float(np.median(symmetry[known & (component == k)]))
            for k in np.unique(component[known])}


def drop_steps(gray: np.ndarray, mask: np.ndarray, min_symmetry: float,
               margin_px: float = 3.0) -> tuple[np.ndarray, int]:
    """``mask`` less its components that are steps (median symmetry below ``min_symmetry``); and how many."""
    mask = mask.astype(bool)
    labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[1]
    steps = [label for label, value in _symmetry(gray, mask, labels, margin_px).items() if value < min_symmetry]
    if not steps:
        return mask, 0
    return mask & ~np.isin(labels, steps), len(steps)
