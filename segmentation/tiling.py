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


#: The flips averaged by ``predict_grid(..., flip_average=True)``: left-right, up-down, both.
FLIPS = ((slice(None), slice(None, None, -1)), (slice(None, None, -1), slice(None)),
         (slice(None, None, -1), slice(None, None, -1)))


def _grid_of_padded(model: GridNet, padded: np.ndarray, patch_px: tuple[int, int], batch_size: int,
                    device: str | torch.device) -> np.ndarray:
    """Crack confidence per cell of an image already padded to whole patches (rows × cols of all patches)."""
    pw, ph = patch_px
    in_w, in_h = model.config.input_px
    gw, gh = model.config.grid
    origins = tile_origins(padded.shape[1], padded.shape[0], patch_px)
    full = np.zeros((padded.shape[0] // ph * gh, padded.shape[1] // pw * gw), np.float32)
    # channels_last is 2–3× faster for these convolutions on CPU (measured in bench_seg.py).
    model = model.to(device=device, memory_format=torch.channels_last).eval()
    with torch.inference_mode():
        for start in range(0, len(origins), batch_size):
            chunk = origins[start : start + batch_size]
            patches = np.stack(
                [
                    cv2.resize(padded[y : y + ph, x : x + pw], (in_w, in_h), interpolation=cv2.INTER_CUBIC)
                    for x, y in chunk
                ]
            )
            x_t = torch.from_numpy(patches).clamp_(0, 1)[:, None].to(device, memory_format=torch.channels_last)
            probs = model(x_t)[:, 0].float().cpu().numpy()
            for (x, y), p in zip(chunk, probs, strict=True):
                i, j = x // pw, y // ph
                full[j * gh : (j + 1) * gh, i * gw : (i + 1) * gw] = p
    return full


def predict_grid(
    model: GridNet,
    gray: np.ndarray,
    patch_px: tuple[int, int] = DEFAULT_PATCH_PX,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    flip_average: bool = False,
) -> tuple[np.ndarray, GridGeometry]:
    """Crack confidence per grid cell of a whole image.

    ``gray`` is float32 (H, W) in [0, 1]. Returns (probabilities rows×cols, geometry);
    cells that lie wholly in the padding are cropped off. ``flip_average`` also runs the
    padded image flipped left-right, up-down and both, and averages the four grids: four
    times the network's time for a steadier confidence (quay-wall test grid AP 0.780 → 0.805
    with the stage-4 weights). The padded image is whole patches, so a flip maps cells onto cells
    exactly.
    """
    if gray.ndim != 2 or gray.size == 0:
        raise ValueError(f"expected a non-empty 2-D gray image, got shape {gray.shape}")
    h, w = gray.shape
    padded = _padded(gray.astype(np.float32, copy=False), patch_px)
    full = _grid_of_padded(model, padded, patch_px, batch_size, device)
    if flip_average:
        for flip in FLIPS:
            full += _grid_of_padded(model, np.ascontiguousarray(padded[flip]), patch_px, batch_size, device)[flip]
        full /= 1 + len(FLIPS)
    geometry = image_grid(w, h, patch_px, model.config.grid)
    return full[: geometry.rows, : geometry.cols], geometry
