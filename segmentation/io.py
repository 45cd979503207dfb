"""Reading images and writing the per-image segmentation outputs of CONTRACTS.md.

Outputs per image (``<stem>`` = file name without extension):
- ``<stem>.mask.png``: 8-bit, image size, 255 = crack;
- ``<stem>.grid.png``: 16-bit, one pixel per grid cell, round(p × 65535);
- ``<stem>.features.json``: schema ``towerscan.features/1``.
Every file is written atomically (``core.atomic``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from core.atomic import write_bytes_atomic, write_json_atomic
from core.errors import UserError
from core.images import ImageTooLarge, imdecode, imread

#: File endings read as images (lower case).
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp")

FEATURES_SCHEMA = "towerscan.features/1"


def read_gray(path: Path) -> np.ndarray:
    """Gray float32 (H, W) in [0, 1] from an 8- or 16-bit, gray, colour or alpha image.

    16-bit files (TIFF from industrial cameras) keep their full range: they are divided
    by 65535, not truncated to 8 bits. Raises :class:`UserError` naming the file when it
    cannot be decoded (corrupt, empty, not an image) or is over the pixel limit (``core.images``).
    """
    path = Path(path)
    try:
        raw = np.fromfile(path, np.uint8)
    except OSError as e:
        raise UserError(f"{path}: cannot read file ({e.strerror})") from e
    try:
        image = imdecode(path, raw, cv2.IMREAD_UNCHANGED) if raw.size else None
    except ImageTooLarge as e:
        raise UserError(f"{path}: {e}") from e
    if image is None or image.size == 0:
        raise UserError(f"{path}: not a readable image (corrupt, empty or unsupported format)")
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = image[:, :, 0] if image.shape[2] == 1 else cv2.cvtColor(image, code)
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if image.dtype == np.uint16:
        return image.astype(np.float32) / 65535.0
    if image.dtype.kind == "f":
        # Float images carry no fixed range; scale to [0, 1] by their own extremes.
        image = np.nan_to_num(image.astype(np.float32))
        lo, hi = float(image.min()), float(image.max())
        return (image - lo) / (hi - lo) if hi > lo else np.zeros_like(image)
    raise UserError(f"{path}: unsupported pixel type {image.dtype}")


def _encode_png(array: np.ndarray, path: Path) -> bytes:
    ok, buf = cv2.imencode(".png", array)
    if not ok:
        raise RuntimeError(f"{path}: PNG encoding failed")
    return buf.tobytes()


def write_mask(path: Path, mask: np.ndarray) -> Path:
    """8-bit mask PNG, 255 where ``mask`` is true."""
    return write_bytes_atomic(path, _encode_png(np.where(mask, 255, 0).astype(np.uint8), path))


def write_grid(path: Path, probs: np.ndarray) -> Path:
    """16-bit grid PNG, one pixel per cell, value round(p × 65535)."""
    return write_bytes_atomic(path, _encode_png(np.round(np.clip(probs, 0, 1) * 65535).astype(np.uint16), path))


def read_grid(path: Path) -> np.ndarray:
    """Crack confidence per cell back from a ``.grid.png`` (inverse of :func:`write_grid`)."""
    grid = imread(path, cv2.IMREAD_UNCHANGED)
    if grid is None or grid.dtype != np.uint16:
        raise UserError(f"{path}: not a 16-bit grid PNG")
    return grid.astype(np.float64) / 65535.0


def write_features(path: Path, document: dict) -> Path:
    """``<stem>.features.json``; the caller builds the document (see ``segment.features_document``)."""
    if document.get("schema") != FEATURES_SCHEMA:
        raise ValueError(f"features document must carry schema {FEATURES_SCHEMA}")
    return write_json_atomic(path, document)
