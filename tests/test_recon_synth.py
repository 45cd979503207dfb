"""Small synthetic views of a textured tower section with known poses, for the reconstruction tests.

Until the mission simulator's full renderer is used (tests/benchmarks/bench_sfm.py),
these tests render their own: rays of a pinhole camera hit a vertical cylinder of
radius ``radius`` and read a seeded multi-scale noise texture in surface
coordinates (arc length, height), supersampled 2x2. Images are small (320 x 240) so a
whole SfM run takes seconds on two cores.
"""

from __future__ import annotations

import functools
import io
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from geometry.camera import Camera
from geometry.geodesy import enu_to_wgs84
from geometry.optics import Intrinsics, Pose, camera_rays, pose_from_attitude, project
from simulator.exif import exif_bytes, with_exif

RADIUS = 1.75
REFERENCE = {"lat": 32.99, "lon": 112.53, "alt_m": 150.0}
CAMERA = Camera(4.8, 3.6, 320, 240, 4.2, name="synthetic")  # fx = 280 px, a 60-degree field of view
TEXEL_M = 0.001
S_RANGE, H_RANGE = (-0.3, 2.3), (0.3, 2.7)


@functools.lru_cache(maxsize=8)
def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (round((H_RANGE[1] - H_RANGE[0]) / TEXEL_M), round((S_RANGE[1] - S_RANGE[0]) / TEXEL_M))
    out = np.zeros(shape, np.float32)
    for sigma, weight in ((1.5, 0.6), (4.0, 1.0), (12.0, 1.0), (40.0, 0.8)):
        layer = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), sigma)
        out += weight * layer / layer.std()
    return np.clip(128 + 28 * out, 0, 255).astype(np.float32)


def texture(seed: int) -> np.ndarray:
    """A seeded texture over (height, arc length): noise blurred at 1.5 to 40 texels (a copy; cached)."""
    return _texture(seed).copy()


@dataclass(frozen=True)
class View:
    """A rendered image and the pose it was rendered from."""

    image: np.ndarray
    pose: Pose


def intrinsics(size: tuple[int, int] = (320, 240)) -> Intrinsics:
    """The synthetic camera's intrinsics at ``size`` (same field of view)."""
    return Intrinsics(320, 240, CAMERA.fx_px, CAMERA.fy_px, 160.0, 120.0).resized(*size)


def render(tex: np.ndarray, pose: Pose, intr: Intrinsics, blur_px: float = 0.0) -> np.ndarray:
    """The 8-bit grey view of the textured cylinder from ``pose`` (misses are a flat sky)."""
    fine = intr.resized(intr.width * 2, intr.height * 2)
    dirs = camera_rays(fine) @ pose.rotation  # camera -> world: R^T d, row-wise
    origin = pose.centre
    a = dirs[..., 0] ** 2 + dirs[..., 1] ** 2
    b = 2 * (origin[0] * dirs[..., 0] + origin[1] * dirs[..., 1])
    c = origin[0] ** 2 + origin[1] ** 2 - RADIUS ** 2
    disc = b * b - 4 * a * c
    hit = disc > 0
    t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    points = origin + t[..., None] * dirs
    arc = RADIUS * np.arctan2(points[..., 0], points[..., 1])
    map_x = ((arc - S_RANGE[0]) / TEXEL_M).astype(np.float32)
    map_y = ((H_RANGE[1] - points[..., 2]) / TEXEL_M).astype(np.float32)
    image = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderValue=200.0)
    image[~hit | (t <= 0)] = 200.0
    image = cv2.resize(image, (intr.width, intr.height), interpolation=cv2.INTER_AREA)
    if blur_px > 0:
        kernel = np.zeros((int(blur_px) | 1, int(blur_px) | 1), np.float32)
        kernel[kernel.shape[0] // 2, :] = 1.0 / kernel.shape[1]
        image = cv2.filter2D(image, -1, kernel)
    return np.clip(image, 0, 255).astype(np.uint8)


def tower_pose(azimuth_deg: float, height_m: float, standoff_m: float = 0.7) -> Pose:
    """A camera ``standoff_m`` off the surface at (azimuth, height), looking at the axis horizontally."""
    a = np.radians(azimuth_deg)
    centre = (RADIUS + standoff_m) * np.array([np.sin(a), np.cos(a), 0.0]) + [0.0, 0.0, height_m]
    return pose_from_attitude(centre, (azimuth_deg + 180.0) % 360.0, 0.0)


def grid_views(azimuths: list[float], heights: list[float], seed: int = 0, size: tuple[int, int] = (320, 240),
               blur: dict[int, float] | None = None) -> list[View]:
    """Views on an azimuth x height grid, column by column (a vertical-scheme mission)."""
    tex, intr = texture(seed), intrinsics(size)
    poses = [tower_pose(a, h) for a in azimuths for h in heights]
    return [View(render(tex, p, intr, (blur or {}).get(k, 0.0)), p) for k, p in enumerate(poses)]


def write_jpeg(path: Path, image: np.ndarray, pose: Pose | None = None, gps_sigma_m: float = 0.0,
               time: datetime | None = None, rng: np.random.Generator | None = None) -> Path:
    """Write a JPEG, with EXIF GPS of the (noisy) camera centre when ``pose`` is given."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="JPEG", quality=95)
    data = buffer.getvalue()
    if pose is not None:
        rng = rng or np.random.default_rng(0)
        lat, lon, alt = enu_to_wgs84(REFERENCE, pose.centre + rng.normal(0, gps_sigma_m, 3))
        camera = Camera(CAMERA.sensor_width_mm, CAMERA.sensor_height_mm, image.shape[1], image.shape[0],
                        CAMERA.focal_mm, name="synthetic")
        data = with_exif(data, exif_bytes(lat, lon, alt, time or datetime(2025, 6, 1, tzinfo=UTC), camera))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def write_views(folder: Path, views: list[View], gps_sigma_m: float | None = 0.02, prefix: str = "img",
                seed: int = 0) -> list[Path]:
    """Write views as ``<prefix>NNN.jpg``, 3 s apart, with EXIF GPS unless ``gps_sigma_m`` is None."""
    rng = np.random.default_rng(seed)
    start = datetime(2025, 6, 1, 10, 0, tzinfo=UTC)
    return [write_jpeg(folder / f"{prefix}{k:03d}.jpg", v.image, v.pose if gps_sigma_m is not None else None,
                       gps_sigma_m or 0.0, start + timedelta(seconds=3 * k), rng) for k, v in enumerate(views)]


def test_rendered_texture_sits_where_the_camera_model_projects_it():
    """A dark square painted on the texture at (arc, height) appears at the projected pixel."""
    tex = texture(0)
    row, col = round((H_RANGE[1] - 1.5) / TEXEL_M), round((0.5 - S_RANGE[0]) / TEXEL_M)
    tex[row - 15:row + 15, col - 15:col + 15] = 0.0
    pose, intr = tower_pose(np.degrees(0.5 / RADIUS), 1.5), intrinsics()
    image = render(tex, pose, intr)
    point = np.array([[RADIUS * np.sin(0.5 / RADIUS), RADIUS * np.cos(0.5 / RADIUS), 1.5]])
    pixel, depth = project(intr, pose, point)
    u, v = pixel[0]
    assert depth[0] > 0 and abs(u - 160) < 1 and abs(v - 120) < 1
    assert image[int(v), int(u)] < 40 and image[10, 10] > 60
