"""Synthetic binocular data for the stereo tests: chessboard pairs and a textured plane with a dark line,
rendered in two cameras of known intrinsics, distortion and relative pose."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo.rig import Rig, RigCamera, write_rig

SUPERSAMPLE = 4
"""Boards are drawn at this many times the image's resolution, then averaged down."""


@dataclass(frozen=True)
class TrueRig:
    """Two cameras and the right one's pose: ``X_right = R X_left + t``."""

    size: tuple[int, int]
    k_left: np.ndarray
    k_right: np.ndarray
    dist_left: np.ndarray
    dist_right: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray

    def write(self, path: Path) -> Path:
        """This rig as ``rig.yaml`` (the truth: no RMS, no board)."""
        return write_rig(path, Rig(image_size=self.size,
                                   left=RigCamera(K=self.k_left.tolist(), dist=self.dist_left.tolist()),
                                   right=RigCamera(K=self.k_right.tolist(), dist=self.dist_right.tolist()),
                                   R=self.rotation.tolist(), t=self.translation.tolist()))


def rotation_y(degrees: float) -> np.ndarray:
    """Rotation about the camera's y axis (down), by ``degrees``."""
    a = math.radians(degrees)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def true_rig(size: tuple[int, int] = (1024, 768), focal_px: float = 1000.0, baseline_m: float = 0.2,
             toe_in_deg: float = 4.0, distorted: bool = True) -> TrueRig:
    """A rig: the right camera ``baseline_m`` to the left's right, turned ``toe_in_deg`` toward it."""
    w, h = size
    k_left = np.array([[focal_px, 0, w / 2 - 3.5], [0, focal_px * 1.001, h / 2 + 2.0], [0, 0, 1]])
    k_right = np.array([[focal_px * 1.01, 0, w / 2 + 4.0], [0, focal_px * 1.011, h / 2 - 1.5], [0, 0, 1]])
    scale = 1.0 if distorted else 0.0
    dist_left = scale * np.array([-0.08, 0.05, 0.0005, -0.0003, 0.0])
    dist_right = scale * np.array([-0.06, 0.03, -0.0004, 0.0002, 0.0])
    rotation = rotation_y(toe_in_deg)  # its optical axis, R^T z = (-sin a, 0, cos a): turned toward the left camera
    centre_right = np.array([baseline_m, 0.0, 0.0])
    return TrueRig(size, k_left, k_right, dist_left, dist_right, rotation, -rotation @ centre_right)


def render_plane(camera_matrix: np.ndarray, dist: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                 size: tuple[int, int], origin: np.ndarray, axes: np.ndarray, texture: np.ndarray,
                 texel_m: float) -> np.ndarray:
    """A camera's view (gray uint8, sRGB-like) of a textured plane (linear intensity): ``origin`` (3,) and unit
    ``axes`` (2, 3) in the left frame, texture pixel (col, row) at
    ``origin + (col − W/2) texel axes[0] + (row − H/2) texel axes[1]``.

    Every pixel's ray (undistorted, so the view carries the camera's distortion) meets the plane; the texture
    is sampled there (a remap, with 2×2 supersampling against aliasing)."""
    w, h = size
    normal = np.cross(axes[0], axes[1])
    centre = -rotation.T @ translation  # the camera's centre in the left frame
    out = np.zeros((h, w), np.float32)
    for dy in (-0.25, 0.25):
        for dx in (-0.25, 0.25):
            xs, ys = np.meshgrid(np.arange(w) + dx, np.arange(h) + dy)
            pixels = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 2)
            normalised = cv2.undistortPoints(pixels, camera_matrix, dist).reshape(-1, 2)
            rays = np.hstack([normalised, np.ones((len(normalised), 1))]) @ rotation  # into the left frame
            along = ((origin - centre) @ normal) / (rays @ normal)
            hits = centre + rays * along[:, None] - origin
            col = hits @ axes[0] / texel_m + texture.shape[1] / 2
            row = hits @ axes[1] / texel_m + texture.shape[0] / 2
            out += cv2.remap(texture, col.reshape(h, w).astype(np.float32), row.reshape(h, w).astype(np.float32),
                             cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT) / 4.0
    # Stored as a camera stores it, gamma-encoded (about 1/2.2; the width profiles decode it).
    return np.round(255.0 * (np.clip(out, 0, 255) / 255.0) ** (1 / 2.2)).astype(np.uint8)


@dataclass(frozen=True)
class LineScene:
    """A dark straight line on a textured plane: its true 3-D ends (left frame) and width."""

    left: Path
    right: Path
    rig: Path
    start_m: np.ndarray
    end_m: np.ndarray
    width_mm: float
    plane_distance_m: float

    @property
    def length_mm(self) -> float:
        """The line's true length."""
        return float(np.linalg.norm(self.end_m - self.start_m)) * 1000.0


def concrete_texture(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Gray concrete-like texture (float32, 0–255): blotches at several scales, fine grain, pores."""
    h, w = shape
    texture = np.full(shape, 150.0, np.float32)
    for sigma, amplitude in ((24.0, 18.0), (6.0, 14.0), (1.5, 10.0)):
        noise = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
        texture += amplitude * noise / max(float(noise.std()), 1e-6)
    for _ in range(w * h // 4000):  # pores: small dark dots, good SIFT keypoints
        cv2.circle(texture, (int(rng.integers(w)), int(rng.integers(h))), int(rng.integers(1, 4)),
                   float(rng.uniform(60, 110)), -1, cv2.LINE_AA)
    return texture


def line_scene(folder: Path, size: tuple[int, int] = (1024, 768), focal_px: float = 1000.0,
               distance_m: float = 1.0, tilt_deg: float = 20.0, width_mm: float = 3.0, length_mm: float = 300.0,
               angle_deg: float = 70.0, seed: int = 1, distorted: bool = True) -> LineScene:
    """A plane ``distance_m`` before the left camera along its axis, turned ``tilt_deg`` about the vertical, with
    a dark line ``width_mm`` × ``length_mm`` through the axis point at ``angle_deg`` from the plane's horizontal;
    writes ``left.png``, ``right.png`` and ``rig.yaml`` into ``folder``."""
    rig = true_rig(size, focal_px, distorted=distorted)
    texel_m = 0.25e-3
    rng = np.random.default_rng(seed)
    texture = concrete_texture((3200, 3200), rng)
    along = np.array([math.cos(math.radians(angle_deg)), -math.sin(math.radians(angle_deg))])
    half = length_mm / 2000.0 / texel_m
    centre_px = np.array([1600.0, 1600.0])
    ends_px = [centre_px - half * along, centre_px + half * along]
    # The line: a dark slot of exactly the width and length, each texel darkened by the share of it the slot
    # covers (a polygon fill takes in every texel whose centre is on its outline: a texel too wide).
    half_width = width_mm / 2000.0 / texel_m
    low = np.floor(np.minimum(*ends_px) - half_width - 2).astype(int)
    high = np.ceil(np.maximum(*ends_px) + half_width + 2).astype(int)
    rows, cols = np.mgrid[low[1]:high[1], low[0]:high[0]]
    offset = np.stack([cols, rows], axis=-1) - ends_px[0]
    station = offset @ along
    coverage = (np.clip(half_width - np.abs(offset @ np.array([-along[1], along[0]])) + 0.5, 0, 1)
                * np.clip(np.minimum(station, 2 * half - station) + 0.5, 0, 1))
    patch = texture[low[1]:high[1], low[0]:high[0]]
    texture[low[1]:high[1], low[0]:high[0]] = patch * (1 - coverage) + 30.0 * coverage
    axes = np.array([rotation_y(tilt_deg) @ np.array([1.0, 0, 0]), [0.0, 1.0, 0.0]])
    origin = np.array([0.0, 0.0, distance_m])
    folder.mkdir(parents=True, exist_ok=True)
    views = [(rig.k_left, rig.dist_left, np.eye(3), np.zeros(3), "left.png"),
             (rig.k_right, rig.dist_right, rig.rotation, rig.translation, "right.png")]
    for matrix, dist, rotation, translation, name in views:
        cv2.imwrite(str(folder / name), render_plane(matrix, dist, rotation, translation, size, origin, axes,
                                                     texture, texel_m))
    ends_m = [origin + (p[0] - 1600.0) * texel_m * axes[0] + (p[1] - 1600.0) * texel_m * axes[1] for p in ends_px]
    normal = np.cross(axes[0], axes[1])
    return LineScene(folder / "left.png", folder / "right.png", rig.write(folder / "rig.yaml"), ends_m[0],
                     ends_m[1], width_mm, float(abs(origin @ normal)))


def board_views(folder: Path, rig: TrueRig, cols: int = 9, rows: int = 6, square_mm: float = 25.0,
                pairs: int = 8, seed: int = 3) -> Path:
    """``folder/left`` and ``folder/right``: ``pairs`` chessboard pairs in varied poses (0.6–0.9 m away),
    drawn square by square from corners projected with each camera's distortion; returns ``folder``."""
    rng = np.random.default_rng(seed)
    s = square_mm / 1000.0
    for side in ("left", "right"):
        (folder / side).mkdir(parents=True, exist_ok=True)
    made = 0
    while made < pairs:
        angles = np.radians(rng.uniform([-35, -35, -20], [35, 35, 20]))
        board_rotation = cv2.Rodrigues(angles)[0]
        centre = np.array([cols * s / 2, rows * s / 2, 0.0])
        position = np.array([rng.uniform(-0.04, 0.24), rng.uniform(-0.1, 0.1), rng.uniform(0.6, 0.9)])
        to_left = position - board_rotation @ centre
        if not all(_board_inside(rig, rotation @ board_rotation, rotation @ to_left + translation, matrix, dist,
                                 cols, rows, s) for matrix, dist, rotation, translation in (
                (rig.k_left, rig.dist_left, np.eye(3), np.zeros(3)),
                (rig.k_right, rig.dist_right, rig.rotation, rig.translation))):
            continue
        for matrix, dist, rotation, translation, side in (
                (rig.k_left, rig.dist_left, np.eye(3), np.zeros(3), "left"),
                (rig.k_right, rig.dist_right, rig.rotation, rig.translation, "right")):
            r_cam = rotation @ board_rotation
            t_cam = rotation @ to_left + translation
            # Drawn 4× finer and averaged down: a polygon fill alone puts corners 0.1-0.5 px off.
            fine = SUPERSAMPLE * matrix
            fine[:2, 2] += (SUPERSAMPLE - 1) / 2.0  # pixel centres at integers (OpenCV's convention)
            fine[2] = [0, 0, 1]
            image = np.full((rig.size[1] * SUPERSAMPLE, rig.size[0] * SUPERSAMPLE), 90, np.uint8)
            margin = [(-2, -2), (cols + 1, -2), (cols + 1, rows + 1), (-2, rows + 1)]
            _fill(image, margin, s, r_cam, t_cam, fine, dist, 235)
            for a in range(-1, cols):
                for b in range(-1, rows):
                    if (a + b) % 2 == 0:
                        _fill(image, [(a, b), (a + 1, b), (a + 1, b + 1), (a, b + 1)], s, r_cam, t_cam, fine,
                              dist, 20)
            image = cv2.resize(image, rig.size, interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(folder / side / f"board_{made:02d}.png"), cv2.GaussianBlur(image, (0, 0), 0.7))
        made += 1
    return folder


def _board_inside(rig: TrueRig, rotation: np.ndarray, translation: np.ndarray, matrix: np.ndarray, dist: np.ndarray,
                  cols: int, rows: int, square_m: float) -> bool:
    """Whether the board with its white margin lies inside the image, 20 px kept free."""
    margin = np.array([[-2, -2, 0], [cols + 1, -2, 0], [cols + 1, rows + 1, 0], [-2, rows + 1, 0]]) * square_m
    projected = cv2.projectPoints(margin, cv2.Rodrigues(rotation)[0], translation, matrix, dist)[0].reshape(-1, 2)
    return bool(np.all(projected >= 20) and np.all(projected <= np.array(rig.size) - 20))


def _fill(image: np.ndarray, corners: list[tuple[int, int]], square_m: float, rotation: np.ndarray,
          translation: np.ndarray, matrix: np.ndarray, dist: np.ndarray, value: int) -> None:
    """Fill the board polygon of square ``corners`` (edges sampled so that distortion bends them)."""
    outline = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1], strict=True):
        for f in np.linspace(0, 1, 16, endpoint=False):
            outline.append([(x0 + f * (x1 - x0)) * square_m, (y0 + f * (y1 - y0)) * square_m, 0.0])
    projected = cv2.projectPoints(np.array(outline), cv2.Rodrigues(rotation)[0], translation, matrix, dist)[0]
    cv2.fillPoly(image, [np.round(projected.reshape(-1, 2) * 16).astype(np.int32)], value, cv2.LINE_AA, shift=4)
