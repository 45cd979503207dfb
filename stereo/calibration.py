"""Calibrate a binocular rig from chessboard pairs: ``PAIRS/left/`` and ``PAIRS/right/`` → ``rig.yaml``.

Zhang's method as OpenCV implements it: the board's inner corners found in both images of a pair
(``findChessboardCorners``, refined to sub-pixel by ``cornerSubPix``), each camera's intrinsics and
distortion (k1 k2 p1 p2 k3) from its own views (``calibrateCamera``), then the pose of the right
camera relative to the left (``stereoCalibrate``), with the intrinsics held (the default) or refined
together with it. The board's unit is the metre (``square_mm / 1000``), so ``t`` is in metres.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
from pydantic import Field

from core.errors import UserError
from core.images import imread
from core.models import Strict
from segmentation.io import IMAGE_SUFFIXES
from stereo.rig import Rig, RigBoard, RigCamera, write_rig

SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
STEREO_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-7)


class CalibrationOptions(Strict):
    """How a rig is calibrated: the board (inner corners, square side), and what is required of the pairs."""

    cols: Annotated[int, Field(ge=2)]
    """Inner corners along a row of the board (OpenCV's pattern width)."""
    rows: Annotated[int, Field(ge=2)]
    """Inner corners along a column."""
    square_mm: Annotated[float, Field(gt=0)]
    min_pairs: Annotated[int, Field(ge=3)] = 5
    """Fewest pairs with the board found in both images: fewer leave the focal length and the distortion
    poorly constrained (Zhang needs three views for the intrinsics alone)."""
    refine_intrinsics: bool = False
    """False: ``stereoCalibrate`` with ``CALIB_FIX_INTRINSIC`` (each camera's own calibration kept);
    True: intrinsics refined together with R, t (``CALIB_USE_INTRINSIC_GUESS``)."""
    subpix_window_px: Annotated[int, Field(ge=2)] = 11
    """Half-size of ``cornerSubPix``'s search window."""


def parse_board(text: str) -> tuple[int, int]:
    """``--board COLSxROWS`` (inner corners) → (cols, rows); anything else is a :class:`UserError`."""
    cols, sep, rows = text.lower().partition("x")
    if not sep or not cols.isdigit() or not rows.isdigit() or int(cols) < 2 or int(rows) < 2:
        raise UserError(f"--board {text!r}: expected COLSxROWS inner corners, e.g. 9x6")
    return int(cols), int(rows)


def board_pairs(pairs_dir: Path) -> list[tuple[Path, Path]]:
    """(left, right) image files of ``pairs_dir/left`` and ``pairs_dir/right`` matched by stem, sorted.

    Folders missing, empty or not pairing up (a stem on one side only) are a :class:`UserError`."""
    sides = {}
    for side in ("left", "right"):
        folder = Path(pairs_dir) / side
        if not folder.is_dir():
            raise UserError(f"{pairs_dir}: no {side}/ folder (expected left/ and right/ with the same stems)")
        sides[side] = {p.stem: p for p in sorted(folder.iterdir())
                       if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}
    left, right = sides["left"], sides["right"]
    if not left or not right:
        raise UserError(f"{pairs_dir}: left/ has {len(left)} images and right/ {len(right)}; need pairs in both")
    unpaired = sorted(set(left) ^ set(right))
    if unpaired:
        first = unpaired[0]
        where = "left/" if first in left else "right/"
        raise UserError(f"{pairs_dir}: {len(unpaired)} image(s) without a partner of the same stem, "
                        f"e.g. {where}{first} ({len(left)} left, {len(right)} right)")
    return [(left[stem], right[stem]) for stem in sorted(left)]


def find_corners(gray: np.ndarray, pattern: tuple[int, int], window_px: int) -> np.ndarray | None:
    """The board's inner corners (N, 1, 2), sub-pixel, or None where the whole board is not seen."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not found:
        return None
    return cv2.cornerSubPix(gray, corners, (window_px, window_px), (-1, -1), SUBPIX_CRITERIA)


def board_points(options: CalibrationOptions) -> np.ndarray:
    """The inner corners on the board, metres, row by row as ``findChessboardCorners`` orders them."""
    grid = np.mgrid[0:options.cols, 0:options.rows].T.reshape(-1, 2)
    return np.hstack([grid * options.square_mm / 1000.0, np.zeros((len(grid), 1))]).astype(np.float32)


def _read_gray(path: Path) -> np.ndarray:
    image = imread(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise UserError(f"{path}: cannot decode the image")
    return image


def calibrate_rig(pairs_dir: Path, output: Path, options: CalibrationOptions) -> Path:
    """Calibrate the rig from the board pairs in ``pairs_dir`` and write ``output`` (``rig.yaml``); returns it.

    Too few pairs with the board found in both images, images of differing sizes, or folders that do not
    pair up are a one-line :class:`UserError`.
    """
    pairs = board_pairs(Path(pairs_dir))
    pattern = (options.cols, options.rows)
    size: tuple[int, int] | None = None
    first: Path | None = None
    left_corners, right_corners = [], []
    for left_path, right_path in pairs:
        corners = []
        for path in (left_path, right_path):
            gray = _read_gray(path)
            shape = (gray.shape[1], gray.shape[0])
            if size is None:
                size, first = shape, path
            elif shape != size:
                raise UserError(f"{path}: {shape[0]}x{shape[1]} px, but {first} is {size[0]}x{size[1]}; "
                                "every image of the rig must have one size")
            corners.append(find_corners(gray, pattern, options.subpix_window_px))
        if corners[0] is not None and corners[1] is not None:
            left_corners.append(corners[0])
            right_corners.append(corners[1])
    used = len(left_corners)
    if used < options.min_pairs:
        raise UserError(f"{pairs_dir}: board {options.cols}x{options.rows} found in both images of {used} of "
                        f"{len(pairs)} pairs; need at least {options.min_pairs}")
    assert size is not None  # at least one pair was read
    objects = [board_points(options)] * used
    cameras = []
    for corners in (left_corners, right_corners):
        _, matrix, dist, _, _ = cv2.calibrateCamera(objects, corners, size, None, None)
        cameras.append((matrix, dist.ravel()[:5]))
    flags = cv2.CALIB_USE_INTRINSIC_GUESS if options.refine_intrinsics else cv2.CALIB_FIX_INTRINSIC
    rms, k_left, d_left, k_right, d_right, rotation, translation, _, _ = cv2.stereoCalibrate(
        objects, left_corners, right_corners, cameras[0][0], cameras[0][1], cameras[1][0], cameras[1][1], size,
        criteria=STEREO_CRITERIA, flags=flags)
    rig = Rig(image_size=size,
              left=RigCamera(K=k_left.tolist(), dist=d_left.ravel()[:5].tolist()),
              right=RigCamera(K=k_right.tolist(), dist=d_right.ravel()[:5].tolist()),
              R=rotation.tolist(), t=translation.ravel().tolist(), rms_px=float(rms), pairs_used=used,
              board=RigBoard(cols=options.cols, rows=options.rows, square_mm=options.square_mm))
    return write_rig(Path(output), rig)
