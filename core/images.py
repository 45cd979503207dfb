"""Image files opened safely: the pixel count is read from the header and checked before any pixel is allocated.

Every image reader of towerscan (Pillow or OpenCV) opens its file through :func:`open_image` or
:func:`imread`, so one limit, :func:`max_image_pixels`, holds everywhere: a 60,000 x 60,000 px header (a
few kB of file) would otherwise ask for 10.8 GB before the decoder found anything wrong.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from core.errors import UserError

MAX_PIXELS_ENV = "TOWERSCAN_MAX_IMAGE_PIXELS"
"""Environment variable that sets the pixel limit (a whole number of pixels)."""
DEFAULT_MAX_PIXELS = 400_000_000
"""400 MP: twice the largest stills of inspection payloads (a 100 MP medium format, a 184 MP stitched pano
still passes), and 1.2 GB as 8-bit RGB, which a worker can hold; a decompression bomb is far above it."""

# Pillow's own bomb check (a warning above 89 MP, an error above 179 MP) would refuse images the configured
# limit allows; the limit is ours, checked in open_image right after the header is read.
Image.MAX_IMAGE_PIXELS = None


class ImageTooLarge(OSError):
    """An image whose header declares more pixels than :func:`max_image_pixels`; nothing was decoded.

    An ``OSError``, so that readers that skip unreadable images skip this one too, with its reason; the
    message leaves the file to ``path``, for the reader to name as it names its files.
    """

    def __init__(self, path: Path, message: str) -> None:
        super().__init__(message)
        self.path = Path(path)


def max_image_pixels() -> int:
    """The pixel limit: ``TOWERSCAN_MAX_IMAGE_PIXELS`` where set, else :data:`DEFAULT_MAX_PIXELS`."""
    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_PIXELS
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        value = 0
    if value <= 0:
        raise UserError(f"{MAX_PIXELS_ENV}: expected a whole number of pixels over 0, got {text!r}")
    return value


def check_pixels(path: Path, width: int, height: int) -> None:
    """Raise :class:`ImageTooLarge` where ``width`` x ``height`` is over the limit."""
    limit = max_image_pixels()
    if width * height > limit:
        raise ImageTooLarge(path, f"too large: {width}x{height} px ({width * height / 1e6:.3g} MP) is over the "
                                  f"limit of {limit / 1e6:.3g} MP (set {MAX_PIXELS_ENV} to allow it)")


def open_image(path: Path) -> Image.Image:
    """The image opened lazily by Pillow (only its header read), refused with :class:`ImageTooLarge` when over the
    pixel limit; the caller closes it (``with open_image(path) as image:``) and decodes with ``load``."""
    image = Image.open(path)
    try:
        check_pixels(path, *image.size)
    except ImageTooLarge:
        image.close()
        raise
    return image


def _header_size(source: Path | io.BytesIO) -> tuple[int, int] | None:
    """(width, height) from the header, or None where Pillow does not know the format."""
    try:
        with Image.open(source) as image:
            return image.size
    except (OSError, SyntaxError, ValueError):
        return None


def imread(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """``cv2.imread`` after the header's pixel count was checked (:class:`ImageTooLarge` when over the limit).

    Returns None where OpenCV cannot decode the file, as ``cv2.imread`` does. Where Pillow cannot read the
    header (a format only OpenCV knows) OpenCV's own bound, ``OPENCV_IO_MAX_IMAGE_PIXELS`` (2^30), applies.
    """
    if (size := _header_size(Path(path))) is not None:
        check_pixels(path, *size)
    return cv2.imread(str(path), flags)


def imdecode(path: Path, raw: np.ndarray, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """``cv2.imdecode`` of the bytes ``raw`` read from ``path``, after the same header check as :func:`imread`."""
    if (size := _header_size(io.BytesIO(memoryview(raw)))) is not None:
        check_pixels(path, *size)
    return cv2.imdecode(raw, flags)
