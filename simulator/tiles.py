"""Training patches: rendered images cut into the seed's 341x227 patches with grid labels.

CONTRACTS.md, "Tiling": patches are a fixed size in original pixels, from the top-left
corner, the last row and column padded (mirrored, as the segmentation's inference pads);
a grid cell is the patch divided by the network's output grid (31 x 19 for the seed's
496 x 304 input: 11 x 11.95 px) and is a crack if the centre of any crack pixel of the
mask falls in it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

PATCH_PX = (341, 227)
GRID = (31, 19)
"""Output grid (cols, rows) of seed 002's network on a patch: 496 x 304 input, 16x downsampling."""


@dataclass(frozen=True)
class Patch:
    """One patch: its place in the image, the pixels, the mask and the grid labels (rows, cols)."""

    row: int
    col: int
    image: np.ndarray
    mask: np.ndarray
    labels: np.ndarray


def grid_labels(mask: np.ndarray, grid: tuple[int, int] = GRID) -> np.ndarray:
    """Labels (rows, cols) bool of one patch's mask: true where a crack pixel's centre lies in the cell."""
    height, width = mask.shape
    cols, rows = grid
    cell_x, cell_y = width / cols, height / rows
    ys, xs = np.nonzero(mask)
    labels = np.zeros((rows, cols), bool)
    labels[np.minimum(((ys + 0.5) / cell_y).astype(int), rows - 1),
           np.minimum(((xs + 0.5) / cell_x).astype(int), cols - 1)] = True
    return labels


def patches(image: np.ndarray, mask: np.ndarray, patch_px: tuple[int, int] = PATCH_PX,
            grid: tuple[int, int] = GRID) -> Iterator[Patch]:
    """The patches of an image (H, W[, C]) and its crack mask (H, W) bool, row by row."""
    pw, ph = patch_px
    height, width = mask.shape
    rows, cols = math.ceil(height / ph), math.ceil(width / pw)
    bottom, right = rows * ph - height, cols * pw - width
    border = cv2.BORDER_REFLECT_101 if min(height, width) > 1 else cv2.BORDER_REPLICATE
    padded = cv2.copyMakeBorder(image, 0, bottom, 0, right, border)
    padded_mask = cv2.copyMakeBorder(mask.astype(np.uint8), 0, bottom, 0, right, border).astype(bool)
    for j in range(rows):
        for i in range(cols):
            window = (slice(j * ph, (j + 1) * ph), slice(i * pw, (i + 1) * pw))
            yield Patch(j, i, padded[window], padded_mask[window], grid_labels(padded_mask[window], grid))
