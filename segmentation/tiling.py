"""Cut an image into fixed-size patches in original pixels, run the grid CNN batched, stitch the grid.

CONTRACTS.md, "Tiling": the network always sees patches of a fixed size in
original image pixels (default 341×227, seed 002's patch: 16×16 of them tile a
5456×3632 image exactly); a smaller image gives fewer patches, padded. Each patch
is resized (bicubic, seed 002) to the network input; the grid cell is the patch
size divided by the network's output grid, e.g. 341/21 × 227/14 px for the
native 336×224 input, 11 × 11.95 px for the seed's 496×304.

Pixel coordinates follow COLMAP: pixel (col, row) covers [col, col+1) × [row, row+1)
and its centre is (col + 0.5, row + 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from segmentation.model import GridNet

#: Seed 002's patch (w, h) in original pixels.
DEFAULT_PATCH_PX = (341, 227)


@dataclass(frozen=True)
class GridGeometry:
    """Where the grid cells of one image lie, in original pixels."""

    rows: int
    cols: int
    cell_px: tuple[float, float]
    """Cell (w, h) in original pixels (not necessarily integers)."""
    origin_px: tuple[float, float] = (0.0, 0.0)
    """Top-left corner of cell (0, 0) in continuous pixel coordinates."""

    def to_json(self) -> dict:
        """The ``grid`` object of ``<stem>.features.json``."""
        return {"rows": self.rows, "cols": self.cols, "cell_px": list(self.cell_px), "origin_px": list(self.origin_px)}

    def pixel_cells(self, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Cell row of every pixel row and cell column of every pixel column (by pixel centre), clipped."""
        rows = np.floor((np.arange(height) + 0.5 - self.origin_px[1]) / self.cell_px[1]).astype(np.int64)
        cols = np.floor((np.arange(width) + 0.5 - self.origin_px[0]) / self.cell_px[0]).astype(np.int64)
        return np.clip(rows, 0, self.rows - 1), np.clip(cols, 0, self.cols - 1)

    def labels_from_mask(self, mask: np.ndarray) -> np.ndarray:
        """Grid labels from a pixel mask: a cell is crack if any crack pixel's centre falls in it."""
        r, c = self.pixel_cells(*mask.shape[:2])
        ys, xs = np.nonzero(mask)
        labels = np.zeros((self.rows, self.cols), bool)
        labels[r[ys], c[xs]] = True
        return labels

    def labels_from_boxes(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        """Grid labels from boxes (x0, y0, x1, y1 in continuous pixels): a cell is crack if its centre is in a box."""
        cx = self.origin_px[0] + (np.arange(self.cols) + 0.5) * self.cell_px[0]
        cy = self.origin_px[1] + (np.arange(self.rows) + 0.5) * self.cell_px[1]
        labels = np.zeros((self.rows, self.cols), bool)
        for x0, y0, x1, y1 in np.asarray(boxes_xyxy, float).reshape(-1, 4):
            labels |= ((cy >= y0) & (cy <= y1))[:, None] & ((cx >= x0) & (cx <= x1))[None, :]
        return labels

    def to_pixels(self, grid: np.ndarray, height: int, width: int) -> np.ndarray:
        """Paint a per-cell array back onto the image (nearest cell per pixel centre)."""
        r, c = self.pixel_cells(height, width)
        return grid[r[:, None], c[None, :]]


def tile_origins(width: int, height: int, patch_px: tuple[int, int] = DEFAULT_PATCH_PX) -> list[tuple[int, int]]:
    """Top-left corners (x, y) of the patches covering a width×height image, row by row."""
    pw, ph = patch_px
    return [(i * pw, j * ph) for j in range(math.ceil(height / ph)) for i in range(math.ceil(width / pw))]


def _padded(gray: np.ndarray, patch_px: tuple[int, int]) -> np.ndarray:
    """Pad the image on the right and bottom to whole patches.

    Mirror padding keeps the texture statistics the network saw in training (a flat
    border would look like a strong edge); a 1-px image cannot be mirrored, so it is
    replicated.
    """
    h, w = gray.shape
    pw, ph = patch_px
    bottom, right = math.ceil(h / ph) * ph - h, math.ceil(w / pw) * pw - w
    border = cv2.BORDER_REFLECT_101 if min(h, w) > 1 else cv2.BORDER_REPLICATE
    return cv2.copyMakeBorder(gray, 0, bottom, 0, right, border)


def image_grid(width: int, height: int, patch_px: tuple[int, int], grid: tuple[int, int]) -> GridGeometry:
    """Grid of a width×height image cut into ``patch_px`` patches of ``grid`` (cols, rows) cells each.

    Cells lying wholly in the padding are left out; integer ceil-division because
    height / (ph / gh) in floats can land a hair above a whole number.
    """
    (pw, ph), (gw, gh) = patch_px, grid
    return GridGeometry(rows=-(-height * gh // ph), cols=-(-width * gw // pw), cell_px=(pw / gw, ph / gh))


#: The flips averaged by ``predict_grid(..., flip_average_above=...)``: left-right, up-down, both.
FLIPS = ((slice(None), slice(None, None, -1)), (slice(None, None, -1), slice(None)),
         (slice(None, None, -1), slice(None, None, -1)))

#: Default gate of the flip average: patches whose plain grid reaches this confidence somewhere.
#: Below the refinement's hysteresis floor (0.3), so a cell the average could lift into a region
#: of interest sits in an averaged patch: on 36 simulated mission images, 5-15 of 4,800 cells at or
#: above 0.3 differ from averaging every patch, and 0-1 at 0.5.
FLIP_AVERAGE_ABOVE = 0.1


def _resized_patches(padded: np.ndarray, patch_px: tuple[int, int], input_px: tuple[int, int]) -> np.ndarray:
    """The patches of an image already padded to whole patches, row by row, resized (bicubic) to the input."""
    pw, ph = patch_px
    origins = tile_origins(padded.shape[1], padded.shape[0], patch_px)
    return np.stack([cv2.resize(padded[y : y + ph, x : x + pw], input_px, interpolation=cv2.INTER_CUBIC)
                     for x, y in origins])


def _patch_grids(model: GridNet, patches: np.ndarray, batch_size: int, device: str | torch.device) -> np.ndarray:
    """Crack confidence per cell of each patch (n, grid rows, grid cols)."""
    # channels_last is 2–3× faster for these convolutions on CPU (measured in bench_seg.py).
    model = model.to(device=device, memory_format=torch.channels_last).eval()
    grids = []
    with torch.inference_mode():
        for start in range(0, len(patches), batch_size):
            chunk = np.ascontiguousarray(patches[start : start + batch_size])
            x_t = torch.from_numpy(chunk).clamp_(0, 1)[:, None].to(device, memory_format=torch.channels_last)
            grids.append(model(x_t)[:, 0].float().cpu().numpy())
    return np.concatenate(grids)


def predict_grid(
    model: GridNet,
    gray: np.ndarray,
    patch_px: tuple[int, int] = DEFAULT_PATCH_PX,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    flip_average_above: float | None = None,
) -> tuple[np.ndarray, GridGeometry]:
    """Crack confidence per grid cell of a whole image.

    ``gray`` is float32 (H, W) in [0, 1]. Returns (probabilities rows×cols, geometry);
    cells that lie wholly in the padding are cropped off.

    ``flip_average_above``: a patch whose plain grid reaches this confidence in some cell
    is also run flipped left-right, up-down and both, and gets the mean of the four grids
    (None: never; 0: every patch). The network is not symmetric, and the mean is the steadier
    confidence (every patch of the quay-wall test tiles: grid AP 0.780 → 0.805 with the
    stage-4 weights); gating it on the patches with a crack candidate keeps the extra time
    to the share of patches that have one (a sixth of ``bench_seg.py``'s 20-MP image, a
    quarter to a half of the simulated missions' images) instead of three more passes over
    the whole image. Patches are run independently, so flipping a patch in place is
    flipping the padded image and reading the patch back.
    """
    if gray.ndim != 2 or gray.size == 0:
        raise ValueError(f"expected a non-empty 2-D gray image, got shape {gray.shape}")
    h, w = gray.shape
    (pw, ph), (gw, gh) = patch_px, model.config.grid
    padded = _padded(gray.astype(np.float32, copy=False), patch_px)
    patches = _resized_patches(padded, patch_px, model.config.input_px)
    grids = _patch_grids(model, patches, batch_size, device)
    if flip_average_above is not None:
        chosen = np.flatnonzero(grids.max(axis=(1, 2)) >= flip_average_above)
        if len(chosen):
            total = grids[chosen]
            for flip in FLIPS:
                per_patch = (slice(None), *flip)
                total = total + _patch_grids(model, patches[chosen][per_patch], batch_size, device)[per_patch]
            grids[chosen] = total / (1 + len(FLIPS))
    patch_rows, patch_cols = padded.shape[0] // ph, padded.shape[1] // pw
    full = grids.reshape(patch_rows, patch_cols, gh, gw).transpose(0, 2, 1, 3).reshape(patch_rows * gh, patch_cols * gw)
    geometry = image_grid(w, h, patch_px, model.config.grid)
    return full[: geometry.rows, : geometry.cols], geometry
