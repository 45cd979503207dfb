"""``rig.yaml`` (``towerscan.rig/1``): a calibrated binocular rig, read and written here.

The right camera's frame is reached from the left's by ``X_right = R X_left + t`` (OpenCV's
``stereoCalibrate`` R and T), ``t`` in metres; both cameras share one image size. The
simulator writes the true rig in the same format (``rms_px: null``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, ValidationError

from core.atomic import write_text_atomic
from core.errors import UserError
from core.models import Strict
from core.yamlio import format_validation_error, read_yaml

RIG_SCHEMA = "towerscan.rig/1"

Row3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Matrix3 = Annotated[list[Row3], Field(min_length=3, max_length=3)]


class RigCamera(Strict):
    """One camera of the rig: the intrinsic matrix and OpenCV's five distortion terms (k1 k2 p1 p2 k3)."""

    K: Matrix3
    dist: Annotated[list[float], Field(min_length=5, max_length=5)]

    @property
    def matrix(self) -> np.ndarray:
        """K as a 3×3 array."""
        return np.asarray(self.K, dtype=float)

    @property
    def distortion(self) -> np.ndarray:
        """The distortion terms as an array of five."""
        return np.asarray(self.dist, dtype=float)


class RigBoard(Strict):
    """The chessboard the rig was calibrated with: inner corners per row and column, square side."""

    cols: Annotated[int, Field(ge=2)]
    rows: Annotated[int, Field(ge=2)]
    square_mm: Annotated[float, Field(gt=0)]


class Rig(Strict):
    """The contents of ``rig.yaml``."""

    schema_: Literal["towerscan.rig/1"] = Field(RIG_SCHEMA, alias="schema")
    image_size: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]]
    """(width, height) in pixels, the same for both cameras."""
    left: RigCamera
    right: RigCamera
    R: Matrix3
    t: Row3
    rms_px: Annotated[float, Field(ge=0)] | None = None
    """Stereo reprojection RMS of the calibration; null for a simulator's true rig."""
    pairs_used: Annotated[int, Field(ge=0)] | None = None
    board: RigBoard | None = None

    @property
    def rotation(self) -> np.ndarray:
        """R as a 3×3 array."""
        return np.asarray(self.R, dtype=float)

    @property
    def translation(self) -> np.ndarray:
        """t as an array of three, metres."""
        return np.asarray(self.t, dtype=float)

    @property
    def baseline_m(self) -> float:
        """Distance between the two optical centres."""
        return float(np.linalg.norm(self.translation))


def read_rig(path: Path) -> Rig:
    """Read and validate ``rig.yaml``; a wrong schema or any bad field is a one-line :class:`UserError`."""
    data, index = read_yaml(Path(path))
    if not isinstance(data, dict):
        raise UserError(f"{path}: not a rig file (expected a mapping with schema: {RIG_SCHEMA})")
    if data.get("schema") != RIG_SCHEMA:
        raise UserError(f"{path}: schema is {data.get('schema')!r}, expected {RIG_SCHEMA!r}")
    try:
        return Rig.model_validate(data)
    except ValidationError as err:
        raise UserError(format_validation_error(Path(path), err, index)) from err


def _flow(values: np.ndarray | list, digits: int) -> str:
    """A YAML flow sequence of numbers (nested lists kept), ``digits`` significant figures."""
    sequence = list | tuple | np.ndarray
    if isinstance(values, sequence) and len(values) and isinstance(values[0], sequence):
        return "[" + ", ".join(_flow(row, digits) for row in values) + "]"
    return "[" + ", ".join(f"{float(v):.{digits}g}" for v in values) + "]"


def write_rig(path: Path, rig: Rig) -> Path:
    """Write ``rig.yaml`` in the contract's layout (one line per camera, flow sequences), atomically."""
    def camera(c: RigCamera) -> str:
        return f"{{K: {_flow(c.K, 10)}, dist: {_flow(c.dist, 8)}}}"

    board = ("null" if rig.board is None
             else f"{{cols: {rig.board.cols}, rows: {rig.board.rows}, square_mm: {rig.board.square_mm:g}}}")
    lines = [
        f"schema: {RIG_SCHEMA}",
        f"image_size: [{rig.image_size[0]}, {rig.image_size[1]}]",
        f"left:  {camera(rig.left)}",
        f"right: {camera(rig.right)}",
        f"R: {_flow(rig.R, 12)}      # X_right = R X_left + t (OpenCV stereoCalibrate's R, T)",
        f"t: {_flow(rig.t, 10)}      # metres",
        f"rms_px: {'null' if rig.rms_px is None else f'{rig.rms_px:.4f}'}",
        f"pairs_used: {'null' if rig.pairs_used is None else rig.pairs_used}",
        f"board: {board}",
    ]
    return write_text_atomic(Path(path), "\n".join(lines) + "\n")
