"""Collect the images of a job: decode each once, read its metadata, skip and list what is unreadable.

Formats: JPEG, PNG, TIFF (8- or 16-bit, grey or colour). Metadata: EXIF size, camera
make/model, focal length (mm and 35 mm equivalent), capture time, GPS, and DJI's XMP
gimbal and flight angles where present. A corrupt or truncated file is never a crash:
it is returned in ``skipped`` with the reason.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np
from PIL import ExifTags, Image

from core.images import ImageTooLarge, imread, open_image

IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff"})

_DJI_XMP = ("GimbalYawDegree", "GimbalPitchDegree", "GimbalRollDegree", "FlightYawDegree", "FlightPitchDegree",
            "FlightRollDegree", "RelativeAltitude", "AbsoluteAltitude")


@dataclass(frozen=True)
class ImageInfo:
    """One readable input image and what its file says about itself."""

    path: Path
    name: str
    """Unique name of the image in the job (``folder/file`` when several folders are given)."""
    width: int
    height: int
    bit_depth: int
    make_model: str | None = None
    focal_mm: float | None = None
    focal_35mm: float | None = None
    time: datetime | None = None
    gps: tuple[float, float, float] | None = None
    """(lat, lon, altitude m) from EXIF; the altitude is whatever the camera wrote (see ``xmp``)."""
    xmp: dict[str, float] = field(default_factory=dict)
    """DJI ``drone-dji:`` angles in degrees and altitudes in metres, where present."""

    @property
    def camera_key(self) -> tuple[str, int, int, float]:
        """What identifies one physical camera: model, pixel grid and focal length."""
        return (self.make_model or "unknown", self.width, self.height, round(self.focal_mm or 0.0, 2))


@dataclass
class Collection:
    """The readable images in a stable order and the files that were skipped with their reasons."""

    images: list[ImageInfo]
    skipped: list[tuple[str, str]]


def _rational(value: object) -> float:
    if isinstance(value, tuple) and len(value) == 2:
        return float(value[0]) / float(value[1]) if value[1] else 0.0
    return float(value)  # type: ignore[arg-type]


def _gps(gps_ifd: dict) -> tuple[float, float, float] | None:
    tags = {ExifTags.GPSTAGS.get(key, key): value for key, value in gps_ifd.items()}
    if "GPSLatitude" not in tags or "GPSLongitude" not in tags:
        return None

    def degrees(dms: tuple, ref: str, negative: str) -> float:
        d, m, s = (_rational(v) for v in dms)
        return (-1.0 if ref == negative else 1.0) * (d + m / 60.0 + s / 3600.0)

    lat = degrees(tags["GPSLatitude"], str(tags.get("GPSLatitudeRef", "N")), "S")
    lon = degrees(tags["GPSLongitude"], str(tags.get("GPSLongitudeRef", "E")), "W")
    alt = _rational(tags.get("GPSAltitude", 0.0))
    ref = tags.get("GPSAltitudeRef", 0)
    if ref in (1, b"\x01"):
        alt = -alt
    return lat, lon, alt


def parse_dji_xmp(xmp: bytes | str) -> dict[str, float]:
    """The ``drone-dji:`` fields of an XMP packet, as attributes or elements (both occur)."""
    text = xmp.decode("utf-8", "replace") if isinstance(xmp, bytes) else xmp
    out: dict[str, float] = {}
    for key in _DJI_XMP:
        match = re.search(rf'drone-dji:{key}\s*=\s*"([-+0-9.eE]+)"', text) or re.search(
            rf"<drone-dji:{key}>\s*([-+0-9.eE]+)\s*</drone-dji:{key}>", text)
        if match:
            out[key] = float(match.group(1))
    return out


def _metadata(image: Image.Image) -> dict:
    exif = image.getexif()
    sub = exif.get_ifd(0x8769)
    make = " ".join(str(exif.get(tag, "")).strip("\x00 ") for tag in (0x010F, 0x0110)).strip() or None
    focal = sub.get(0x920A)
    focal_35 = sub.get(0xA405)
    stamp = sub.get(0x9003) or exif.get(0x0132)
    time = None
    if stamp:
        try:
            time = datetime.strptime(str(stamp).strip("\x00 "), "%Y:%m:%d %H:%M:%S")
        except ValueError:
            time = None
    xmp = image.info.get("xmp") or image.info.get("XML:com.adobe.xmp")
    return {"make_model": make, "focal_mm": _rational(focal) if focal else None,
            "focal_35mm": float(focal_35) if focal_35 else None, "time": time,
            "gps": _gps(exif.get_ifd(0x8825)), "xmp": parse_dji_xmp(xmp) if xmp else {}}


def decode(path: Path) -> tuple[np.ndarray, dict]:
    """Pixels (H, W) or (H, W, 3), uint8 or uint16, and the metadata; raises ``OSError`` if unreadable
    (:class:`ImageTooLarge` over the pixel limit, before decoding).

    Pillow decodes fully (``load``), so a truncated JPEG raises instead of coming back
    half grey; OpenCV takes the TIFFs Pillow has no mode for (16-bit colour).
    """
    try:
        with open_image(path) as image:
            image.load()
            meta = _metadata(image)
            if image.mode in ("I;16", "I;16B", "I;16L", "I"):
                return np.asarray(image, dtype=np.uint16), meta
            bits = getattr(image, "tag_v2", {}).get(258, (8,))
            if max(bits if isinstance(bits, tuple) else (bits,)) <= 8:
                return np.asarray(image.convert("L" if image.mode in ("L", "LA", "1") else "RGB")), meta
    except ImageTooLarge:
        raise
    except (OSError, SyntaxError, ValueError) as err:
        if path.suffix.lower() not in (".tif", ".tiff"):
            raise OSError(str(err) or type(err).__name__) from err
        meta = {}
    # 16-bit colour TIFF: Pillow would cut it to 8 bits, OpenCV keeps it.
    pixels = imread(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if pixels is None:
        raise OSError("not a readable image")
    if pixels.ndim == 3:
        pixels = cv2.cvtColor(pixels[..., :3], cv2.COLOR_BGR2RGB)
    return pixels, meta


def to_gray8(pixels: np.ndarray) -> np.ndarray:
    """8-bit grey of decoded pixels; 16-bit is stretched by its own 0.1-99.9 % range, not just >> 8,
    since 16-bit TIFFs from inspection cameras often use a small part of the range."""
    gray = pixels if pixels.ndim == 2 else cv2.cvtColor(pixels, cv2.COLOR_RGB2GRAY)
    if gray.dtype == np.uint8:
        return gray
    low, high = np.percentile(gray, [0.1, 99.9])
    return np.clip((gray.astype(np.float32) - low) * (255.0 / max(high - low, 1.0)), 0, 255).astype(np.uint8)


def to_rgb8(pixels: np.ndarray) -> np.ndarray:
    """8-bit RGB (or grey) of decoded pixels, with the same stretch as :func:`to_gray8` for 16-bit."""
    if pixels.dtype == np.uint8:
        return pixels
    low, high = np.percentile(pixels, [0.1, 99.9])
    return np.clip((pixels.astype(np.float32) - low) * (255.0 / max(high - low, 1.0)), 0, 255).astype(np.uint8)


def _image_files(folders: list[Path]) -> Iterator[tuple[Path, str]]:
    """Image files with unique names: the file name alone for one folder, ``folder/file`` for several."""
    several = len(folders) > 1
    labels: dict[str, int] = {}
    for folder in folders:
        label = folder.name or "images"
        labels[label] = labels.get(label, 0) + 1
        if labels[label] > 1:
            label = f"{label}-{labels[label]}"
        # Dangling links too (is_file() is False for them), so they are listed as skipped, not silently ignored.
        for path in sorted(p for p in Path(folder).rglob("*") if p.is_file() or p.is_symlink()):
            if path.suffix.lower() in IMAGE_SUFFIXES:
                relative = path.relative_to(folder).as_posix()
                yield path, f"{label}/{relative}" if several else relative


def collect_images(folders: list[Path],
                   on_pixels: Callable[[ImageInfo, np.ndarray], None] | None = None) -> Collection:
    """Decode every image of ``folders`` once; ``on_pixels(info, pixels)`` sees each decoded image.

    Files with an image suffix that do not decode are skipped and listed; other files
    are ignored. The callback lets the frames stage score sharpness without a second decode.
    """
    images: list[ImageInfo] = []
    skipped: list[tuple[str, str]] = []
    for path, name in _image_files([Path(f) for f in folders]):
        if not path.exists():
            skipped.append((name, f"a broken link (to {os.readlink(path)}, which does not exist)"))
            continue
        try:
            pixels, meta = decode(path)
        except ImageTooLarge as err:
            skipped.append((name, str(err)))
            continue
        except OSError as err:
            skipped.append((name, f"unreadable: {err}"))
            continue
        if min(pixels.shape[:2]) < 16:
            skipped.append((name, f"too small ({pixels.shape[1]}x{pixels.shape[0]} px)"))
            continue
        info = ImageInfo(path=path, name=name, width=int(pixels.shape[1]), height=int(pixels.shape[0]),
                         bit_depth=16 if pixels.dtype == np.uint16 else 8, **meta)
        images.append(info)
        if on_pixels is not None:
            on_pixels(info, pixels)
    return Collection(images, skipped)
