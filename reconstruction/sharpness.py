"""Sharpness scores, bursts, and the choice of the sharpest shot of each burst.

Seed 002 shoots 3 images per stop and discards the blurred ones; the variance of the
Laplacian is the classic focus measure (blur removes the high frequencies it sums).
It is computed on a copy reduced to a fixed size so that scores of different shots
of one camera compare directly and big images stay cheap.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np

SCORE_SIDE_PX = 1024
"""Images are scored at this longer side (never enlarged)."""


def laplacian_variance(gray: np.ndarray) -> float:
    """Variance of the 3x3 Laplacian of an 8-bit grey image reduced to :data:`SCORE_SIDE_PX`."""
    factor = SCORE_SIDE_PX / max(gray.shape[:2])
    if factor < 1.0:
        gray = cv2.resize(gray, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(gray, cv2.CV_64F, ksize=3).var())


THUMBNAIL_SIDE_PX = 192
"""Shots are compared for the burst grouping at this longer side: the concrete's texture still shows,
a shot's motion blur (up to a few tens of pixels at full size) hardly does, and one band-passed
thumbnail per image (55 kB) fits a survey's thousands in memory."""

THUMBNAIL_TILES = 4
"""... compared tile by tile on a grid of this many tiles a side."""

BURST_MAX_CHANGE = 0.5
"""Two shots are of one stop only when, in every textured tile, less than this share of the band-passed
thumbnails' energy changed between them. Measured on simulated missions (192-256 px thumbnails): shots
of one stop 0.01, with 17 px of motion blur 0.11; consecutive stops 25 % of a frame apart 1.0-1.1,
also where half the frame is sky and ground that do not move (a vertical column beside a pier)."""


def thumbnail(gray: np.ndarray) -> np.ndarray:
    """The 8-bit grey image reduced to :data:`THUMBNAIL_SIDE_PX` and band-passed (difference of Gaussians,
    σ 1 and 3 px: the texture, without the shading), float16; for :func:`view_change`."""
    factor = min(1.0, THUMBNAIL_SIDE_PX / max(gray.shape[:2]))
    small = cv2.resize(gray, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA).astype(np.float32)
    return (cv2.GaussianBlur(small, (0, 0), 1.0) - cv2.GaussianBlur(small, (0, 0), 3.0)).astype(np.float16)


def view_change(first: np.ndarray, second: np.ndarray) -> float:
    """How much the view changed between two :func:`thumbnail` s: the largest share of band-passed energy
    that differs, over the tiles holding at least a quarter of the median tile's energy (0: the same view).

    Tile by tile because a frame can be half sky or ground, which does not move when the drone climbs;
    and not a shift (phase correlation): that locked on to the unmoved horizon there."""
    if first.shape != second.shape:
        return float("inf")
    a, b = first.astype(np.float32), second.astype(np.float32)
    rows = np.linspace(0, a.shape[0], THUMBNAIL_TILES + 1).astype(int)
    cols = np.linspace(0, a.shape[1], THUMBNAIL_TILES + 1).astype(int)
    energy, changed = [], []
    for top, bottom in zip(rows[:-1], rows[1:], strict=True):
        for left, right in zip(cols[:-1], cols[1:], strict=True):
            tile_a, tile_b = a[top:bottom, left:right], b[top:bottom, left:right]
            energy.append(float((tile_a**2).sum() + (tile_b**2).sum()))
            changed.append(float(((tile_a - tile_b) ** 2).sum()))
    energy_array = np.array(energy)
    textured = energy_array >= 0.25 * float(np.median(energy_array))
    if not textured.any() or energy_array.max() <= 0:
        return 0.0
    return float(np.max(np.array(changed)[textured] / energy_array[textured]))


@dataclass(frozen=True)
class Shot:
    """What the burst grouping knows about a shot: name, time, ENU position and thumbnail when known."""

    name: str
    time: datetime | None = None
    position: np.ndarray | None = None
    thumbnail: np.ndarray | None = None
    """:func:`thumbnail` of the decoded image."""


_BURST_NAME = re.compile(r"^(.*\d+)[_-](\d{1,2})$")


def _burst_key(name: str) -> str | None:
    """``stop012_2.jpg`` -> ``stop012``: two number groups, the last short, mean a burst index.
    A single running number (``DJI_0001``) is no burst key."""
    match = _BURST_NAME.match(Path(name).stem)
    return match.group(1) if match else None


def group_bursts(shots: list[Shot], max_gap_s: float = 2.0, max_move_m: float = 0.15,
                 max_change: float = BURST_MAX_CHANGE) -> list[list[int]]:
    """Indices of consecutive shots taken at one stop.

    A shot joins the current burst when it was taken within ``max_gap_s`` of the previous shot and,
    against the burst's first shot, when known: within ``max_move_m`` of its position (flight log or
    EXIF) and with a view that changed less than ``max_change`` (:func:`view_change`). With none
    of these, a ``<stop>_<k>`` file name pattern decides; otherwise each shot stands alone.

    Against the first shot, not the previous one: a close-range column of stops 12 cm and 1.8 s
    apart (0.42 mm GSD) chained into one "burst" of five stops, and four of every five views were
    thrown away. Time and position only narrow it down: the view's change tells stops apart at any scale.
    """
    bursts: list[list[int]] = []
    for index, shot in enumerate(shots):
        if bursts:
            first, previous = shots[bursts[-1][0]], shots[bursts[-1][-1]]
            same: bool | None = None
            if shot.time is not None and previous.time is not None:
                same = abs((shot.time - previous.time).total_seconds()) <= max_gap_s
            if shot.position is not None and first.position is not None:
                near = float(np.linalg.norm(shot.position - first.position)) <= max_move_m
                same = near if same is None else same and near
            if shot.thumbnail is not None and first.thumbnail is not None:
                still = view_change(first.thumbnail, shot.thumbnail) < max_change
                same = still if same is None else same and still
            if same is None:
                key = _burst_key(shot.name)
                same = key is not None and key == _burst_key(previous.name)
            if same:
                bursts[-1].append(index)
                continue
        bursts.append([index])
    return bursts


@dataclass(frozen=True)
class Selection:
    """Per shot: kept or not, and why."""

    keep: list[bool]
    reasons: list[str]
    burst: list[int]


def select_sharpest(scores: list[float], bursts: list[list[int]], blur_ratio: float = 0.35,
                    neighbourhood: int = 7, grids: list[object] | None = None) -> Selection:
    """Keep the sharpest shot of each burst; reject it too when it is blurred against its neighbours.

    "Blurred" is relative, since the score depends on the texture: a burst's best score
    below ``blur_ratio`` x the median best score of the ``neighbourhood`` bursts around
    it is rejected (a whole blurred stop), never a lone shot against itself. ``grids``
    (per shot, e.g. its pixel size; bursts must not mix them) limits the neighbours to
    bursts of the same grid, since the score depends on the resolution too.
    """
    keep = [False] * len(scores)
    reasons = [""] * len(scores)
    burst_of = [0] * len(scores)
    best = [max(burst, key=lambda i: scores[i]) for burst in bursts]
    grid_of = [grids[burst[0]] if grids is not None else None for burst in bursts]
    peers: dict[object, list[int]] = {}
    for number, grid in enumerate(grid_of):
        peers.setdefault(grid, []).append(number)
    place = {number: position for numbers in peers.values() for position, number in enumerate(numbers)}
    half = neighbourhood // 2
    for number, burst in enumerate(bursts):
        same_grid, position = peers[grid_of[number]], place[number]
        window = np.array([scores[best[n]] for n in same_grid[max(0, position - half):position + half + 1]])
        reference = float(np.median(window))
        winner = best[number]
        for i in burst:
            burst_of[i] = number
            if i != winner:
                reasons[i] = f"sharper shot {winner} in burst ({scores[i]:.1f} < {scores[winner]:.1f})"
        if len(window) > 2 and scores[winner] < blur_ratio * reference:
            reasons[winner] = f"blurred ({scores[winner]:.1f} < {blur_ratio} x local median {reference:.1f})"
        else:
            keep[winner] = True
            reasons[winner] = "sharpest of its burst" if len(burst) > 1 else "single shot"
    return Selection(keep, reasons, burst_of)


def write_scores_csv(path: Path, names: list[str], scores: list[float], selection: Selection) -> Path:
    """``frames/sharpness.csv``: image, score, burst, kept, reason."""
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["image", "laplacian_variance", "burst", "kept", "reason"])
        for name, score, burst, kept, reason in zip(names, scores, selection.burst, selection.keep,
                                                     selection.reasons, strict=True):
            writer.writerow([name, f"{score:.3f}", burst, int(kept), reason])
    return Path(path)
