"""Read a video (mp4, mov) as frames at a chosen rate, without writing them all to disk.

Seed 003 extracted its 30 fps flight at ~15 fps before keyframe selection; the rate
here is that choice. Frames come with their time, which the SRT or flight log turns
into a GPS fix.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import UserError


@dataclass(frozen=True)
class VideoFrame:
    """A decoded frame: its index in the file, its time from the start and its RGB pixels."""

    index: int
    time_s: float
    pixels: np.ndarray

    @property
    def name(self) -> str:
        """The file name the frame gets when it is kept."""
        return f"frame_{self.index:06d}.jpg"


def video_fps(path: Path) -> float:
    """The frame rate the container declares."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise UserError(f"{path}: not a readable video")
        return float(capture.get(cv2.CAP_PROP_FPS)) or 30.0
    finally:
        capture.release()


def sampled_indices(frame_count: int, fps: float, rate_hz: float | None) -> list[int]:
    """The frame indices :func:`sample_video` yields: ceil(k * fps / rate), a fractional step so
    30 -> 12 Hz stays even (every frame when ``rate_hz`` is None or above the file's rate)."""
    step = max(1.0, fps / rate_hz) if rate_hz else 1.0
    return sorted({math.ceil(k * step - 1e-6) for k in range(math.ceil(frame_count / step) + 1)} & set(
        range(frame_count)))


def frame_count(path: Path) -> int:
    """The number of frames the container declares."""
    capture = cv2.VideoCapture(str(path))
    try:
        return int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()


def sample_video(path: Path, rate_hz: float | None = None) -> Iterator[VideoFrame]:
    """Frames of ``path`` at about ``rate_hz`` (see :func:`sampled_indices`).

    Frames are decoded sequentially: seeking is slow and inexact in mp4.
    """
    path = Path(path)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise UserError(f"{path}: not a readable video")
    fps = float(capture.get(cv2.CAP_PROP_FPS)) or 30.0
    step = max(1.0, fps / rate_hz) if rate_hz else 1.0
    index, samples, wanted = 0, 0, 0
    try:
        while True:
            ok, bgr = capture.read()
            if not ok:
                break
            if index == wanted:
                yield VideoFrame(index, index / fps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                samples += 1
                wanted = math.ceil(samples * step - 1e-6)  # the rule of sampled_indices
            index += 1
    finally:
        capture.release()
    if index == 0:
        raise UserError(f"{path}: the video has no readable frames")
