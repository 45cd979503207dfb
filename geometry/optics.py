"""The camera as COLMAP sees it: intrinsics, radial distortion, pixel rays, poses, projection.

Conventions (ARCHITECTURE.md): camera x right, y down, z forward; ``cam_from_world``
maps world to camera, X_cam = R X_world + t; the top-left pixel's centre is (0.5, 0.5).
The optional distortion is COLMAP's one-parameter radial model on normalised
coordinates, x_d = x (1 + k1 r^2). Pure numpy, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.camera import Camera


@dataclass(frozen=True)
class Intrinsics:
    """Pixel grid, focal lengths and principal point in pixels, and the radial term k1."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0

    @property
    def model(self) -> str:
        """The COLMAP camera model that holds these numbers exactly."""
        if self.k1 == 0.0:
            return "PINHOLE"
        return "SIMPLE_RADIAL" if self.fx == self.fy else "OPENCV"

    def colmap_params(self) -> list[float]:
        """The PARAMS[] of ``cameras.txt`` for :attr:`model`."""
        if self.model == "PINHOLE":
            return [self.fx, self.fy, self.cx, self.cy]
        if self.model == "SIMPLE_RADIAL":
            return [self.fx, self.cx, self.cy, self.k1]
        return [self.fx, self.fy, self.cx, self.cy, self.k1, 0.0, 0.0, 0.0]

    def resized(self, width: int, height: int) -> Intrinsics:
        """The same field of view on a ``width`` x ``height`` grid (video frames, reduced tests)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=width, height=height, fx=self.fx * sx, fy=self.fy * sy,
                       cx=self.cx * sx, cy=self.cy * sy)


def intrinsics_from_camera(camera: Camera, k1: float = 0.0) -> Intrinsics:
    """Intrinsics of a plan's camera: principal point at the sensor centre."""
    return Intrinsics(camera.width_px, camera.height_px, camera.fx_px, camera.fy_px,
                      camera.width_px / 2.0, camera.height_px / 2.0, k1)


def distort(x: np.ndarray, y: np.ndarray, k1: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised undistorted -> distorted coordinates."""
    factor = 1.0 + k1 * (x * x + y * y)
    return x * factor, y * factor


def undistort(xd: np.ndarray, yd: np.ndarray, k1: float, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort` by fixed-point iteration x = x_d / (1 + k1 |x|^2).

    It contracts while |2 k1 r^2| < 1, i.e. for any lens a UAV inspection would use.
    """
    x, y = xd.copy(), yd.copy()
    if k1 == 0.0:
        return x, y
    for _ in range(iterations):
        factor = 1.0 + k1 * (x * x + y * y)
        x, y = xd / factor, yd / factor
    return x, y


def camera_rays(intr: Intrinsics, offset: tuple[float, float] = (0.5, 0.5)) -> np.ndarray:
    """Camera-frame ray directions (H, W, 3), z = 1, through pixel (col + offset_x, row + offset_y)."""
    u = (np.arange(intr.width) + offset[0] - intr.cx) / intr.fx
    v = (np.arange(intr.height) + offset[1] - intr.cy) / intr.fy
    xd, yd = np.meshgrid(u, v)
    x, y = undistort(xd, yd, intr.k1)
    return np.stack([x, y, np.ones_like(x)], axis=-1)


@dataclass(frozen=True)
class Pose:
    """``cam_from_world`` rotation R (3, 3) and the camera centre C in ENU (t = -R C)."""

    rotation: np.ndarray
    centre: np.ndarray

    @property
    def translation(self) -> np.ndarray:
        """t of X_cam = R X_world + t."""
        return -self.rotation @ self.centre

    def quaternion_wxyz(self) -> np.ndarray:
        """COLMAP's (qw, qx, qy, qz) of R, with qw >= 0."""
        x, y, z, w = Rotation.from_matrix(self.rotation).as_quat()
        q = np.array([w, x, y, z])
        return q if w >= 0 else -q


def pose_from_attitude(position: np.ndarray, heading_deg: float, pitch_deg: float) -> Pose:
    """The pose of a gimballed camera at ``position`` looking along heading and pitch (no roll).

    Forward f = (sin h cos p, cos h cos p, sin p) in ENU, right r = (cos h, -sin h, 0),
    down = f x r, so that right x down = forward (a right-handed camera frame).
    """
    h, p = math.radians(heading_deg), math.radians(pitch_deg)
    forward = np.array([math.sin(h) * math.cos(p), math.cos(h) * math.cos(p), math.sin(p)])
    right = np.array([math.cos(h), -math.sin(h), 0.0])
    down = np.cross(forward, right)
    return Pose(rotation=np.stack([right, down, forward]), centre=np.asarray(position, dtype=float))


def project(intr: Intrinsics, pose: Pose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (n, 2) (COLMAP convention) and camera depth (n,) of ENU ``points`` (n, 3)."""
    cam = (np.asarray(points, dtype=float) - pose.centre) @ pose.rotation.T
    depth = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = distort(cam[:, 0] / depth, cam[:, 1] / depth, intr.k1)
    return np.stack([intr.fx * x + intr.cx, intr.fy * y + intr.cy], axis=-1), depth
