"""The camera's own effects on the linear radiance: exposure, motion blur, vignetting, noise, tone, JPEG.

Order follows the physics: the lens darkens the corners, the scene moves during the
exposure, the sensor adds noise to the charge, the camera applies its tone curve and
compresses.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

TARGET_MEAN = 0.18
"""Auto-exposure aims the frame's mean linear intensity at middle grey."""
TINT = np.array([1.0, 0.97, 0.91], np.float32)
"""Linear RGB of the concrete's grey (slightly warm), applied to the luminance render."""
GAMMA = 1.0 / 2.2


def auto_exposure_gain(radiance: np.ndarray, log_sigma: float, rng: np.random.Generator) -> float:
    """Gain that brings the frame to ``TARGET_MEAN``, times a log-normal shot-to-shot variation."""
    return TARGET_MEAN / max(float(radiance.mean()), 1e-6) * math.exp(rng.normal(0.0, log_sigma))


def motion_blur_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """A normalised straight streak of ``length_px`` at ``angle_deg`` (image x towards y), anti-aliased.

    Points every quarter pixel along the streak are splatted bilinearly into the kernel.
    """
    size = 2 * math.ceil(length_px / 2.0 + 1.0) + 1
    kernel = np.zeros((size, size), np.float32)
    centre = size // 2
    steps = np.linspace(-length_px / 2.0, length_px / 2.0, max(2, int(4 * length_px) + 1))
    x = centre + steps * math.cos(math.radians(angle_deg))
    y = centre + steps * math.sin(math.radians(angle_deg))
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + dy, x0 + dx), weight)
    return kernel / kernel.sum()


def vignetting(width: int, height: int, cx: float, cy: float, strength: float) -> np.ndarray:
    """Relative illumination (H, W): 1 - strength (r / r_corner)^2, r from the principal point."""
    x = np.arange(width) + 0.5 - cx
    y = np.arange(height) + 0.5 - cy
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    return (1.0 - strength * r2 / r2.max()).astype(np.float32)


def develop(radiance: np.ndarray, gain: float, falloff: np.ndarray, noise_sigma: float,
            blur: tuple[float, float] | None, rng: np.random.Generator) -> np.ndarray:
    """Linear radiance (H, W) to an 8-bit RGB image (H, W, 3) as the camera would record it.

    ``blur`` is (length_px, angle_deg) of a motion streak or None; ``falloff`` the vignetting.
    """
    linear = radiance * np.float32(gain) * falloff
    if blur is not None:
        linear = cv2.filter2D(linear, -1, motion_blur_kernel(*blur), borderType=cv2.BORDER_REFLECT)
    rgb = linear[..., None] * TINT
    rgb += rng.normal(0.0, noise_sigma, rgb.shape).astype(np.float32)
    encoded = np.power(np.clip(rgb, 0.0, 1.0), GAMMA)
    return np.round(encoded * 255.0).astype(np.uint8)


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an RGB image."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return data.tobytes()
