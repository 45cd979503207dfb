"""The ``frames`` stage's work: from image folders or a video to the selected frames with positions.

Writes into the stage folder:
- ``images/``: the selected images under their job names (links to the originals when
  COLMAP can read them as they are; 8-bit PNG copies of 16-bit images; JPEGs of the
  kept video frames);
- ``selected.csv``: name, size, camera key, focal prior, ENU position (from the flight
  log, the SRT sidecar or EXIF GPS), time;
- ``sharpness.csv``: every frame's score and the reason it was kept or not;
- ``keyframes.csv`` (video): the keyframe decision of every frame and its reason;
- ``skipped.csv``: unreadable files and why.
"""

from __future__ import annotations

import csv
import logging
import os
from dataclasses import dataclass, fields
from datetime import datetime
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from core.errors import UserError
from core.images import imread
from core.workspace import FRAME_IMAGES
from geometry.geodesy import wgs84_to_enu
from reconstruction.inputs import ImageInfo, collect_images, decode, to_gray8, to_rgb8
from reconstruction.keyframes import KeyframeOptions, KeyframeSelector
from reconstruction.sharpness import (
    BURST_MAX_CHANGE,
    Shot,
    group_bursts,
    laplacian_variance,
    select_sharpest,
    thumbnail,
    write_scores_csv,
)
from reconstruction.sidecars import interpolate_fixes, parse_srt, read_flight_log
from reconstruction.video import frame_count, sample_video, sampled_indices, video_fps


class FramesOptions(BaseModel):
    """Options of the ``frames`` stage (``stages: {frames: ...}`` in the job YAML)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    burst_gap_s: Annotated[float, Field(gt=0)] = 2.0
    """Shots closer in time than this are one burst (with ``burst_move_m`` and ``burst_max_change``)."""
    burst_move_m: Annotated[float, Field(gt=0)] = 0.15
    """... and closer in position than this to the burst's first shot, when positions are known ..."""
    burst_max_change: Annotated[float, Field(gt=0, lt=1)] = BURST_MAX_CHANGE
    """... and with a view that changed less than this from it (``sharpness.BURST_MAX_CHANGE``)."""
    blur_ratio: Annotated[float, Field(ge=0, lt=1)] = 0.35
    """A burst's best shot below this fraction of its neighbours' scores is rejected as blurred."""
    video_rate_hz: Annotated[float, Field(gt=0)] = 15.0
    """Video frames are sampled at this rate before keyframe selection (seed 003: ~15 fps)."""
    video_selection: Literal["keyframes", "uniform"] = "keyframes"
    uniform_count: Annotated[int, Field(ge=3)] | None = None
    """With ``uniform``: this many frames evenly over the video (default: every sampled frame)."""
    keyframes: KeyframeOptions = KeyframeOptions()
    """The keyframe selection of a video (seed 003)."""


@dataclass
class Frame:
    """One selected frame, as ``selected.csv`` records it."""

    name: str
    width: int
    height: int
    camera: str
    focal_px: float | None
    x: float | None = None
    y: float | None = None
    z: float | None = None
    time: str = ""

    @property
    def position(self) -> np.ndarray | None:
        """ENU metres, or None without a fix."""
        return None if self.x is None else np.array([self.x, self.y, self.z], dtype=float)


def _exif_focal_px(info: ImageInfo) -> float | None:
    """Focal length in pixels from the 35 mm equivalent (36 mm across the long side), if written."""
    if info.focal_35mm:
        return info.focal_35mm / 36.0 * max(info.width, info.height)
    return None


def _link_or_convert(info: ImageInfo, images_dir: Path) -> str:
    """Put the image into ``images_dir`` under its job name; returns the name COLMAP will read.

    16-bit images are decoded again here rather than kept from the scoring pass: a
    survey's worth of 16-bit frames does not fit in memory."""
    name = info.name
    if info.bit_depth == 16:
        name = str(Path(name).with_suffix(".png"))
    target = images_dir / name
    target.parent.mkdir(parents=True, exist_ok=True)
    if info.bit_depth == 16:
        rgb = to_rgb8(decode(info.path)[0])
        cv2.imwrite(str(target), rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    else:
        os.symlink(info.path.resolve(), target)
    return name


def write_rows(path: Path, rows: list) -> Path:
    """A CSV of dataclass rows (header from the first row's fields)."""
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        if rows:
            writer.writerow([f.name for f in fields(rows[0])])
            for row in rows:
                writer.writerow(["" if v is None else v for v in (getattr(row, f.name) for f in fields(row))])
    return path


def read_selected(path: Path) -> list[Frame]:
    """Read ``selected.csv`` back."""
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    numbers = [{k: float(row[k]) if row[k] else None for k in ("focal_px", "x", "y", "z")} for row in rows]
    return [Frame(row["name"], int(row["width"]), int(row["height"]), row["camera"], number["focal_px"],
                  number["x"], number["y"], number["z"], row["time"])
            for row, number in zip(rows, numbers, strict=True)]


def _reference(reference: dict[str, float] | None, fixes: list[tuple[float, float, float]]) -> dict[str, float]:
    if reference is not None:
        return reference
    lat, lon, alt = np.mean(np.array(fixes), axis=0)
    return {"lat": float(lat), "lon": float(lon), "alt_m": float(alt)}


def select_images(folders: list[Path], out_dir: Path, settings: FramesOptions, reference: dict[str, float] | None,
                  flight_log: Path | None, log: logging.Logger) -> tuple[list[Frame], dict]:
    """Images: decode, score, keep the sharpest of each burst; positions from the flight log or EXIF."""
    scores: dict[str, float] = {}
    thumbnails: dict[str, np.ndarray] = {}

    def score(info: ImageInfo, pixels: np.ndarray) -> None:
        gray = to_gray8(pixels)
        scores[info.name] = laplacian_variance(gray)
        thumbnails[info.name] = thumbnail(gray)

    collection = collect_images(folders, on_pixels=score)
    for name, reason in collection.skipped:
        log.warning("skipped %s: %s", name, reason)
    write_rows(out_dir / "skipped.csv", [_Skip(n, r) for n, r in collection.skipped])
    images = collection.images
    log_rows = {Path(r.image).name: r for r in read_flight_log(flight_log)} if flight_log else {}
    geodetic: dict[str, tuple[float, float, float]] = {}
    times: dict[str, datetime | None] = {}
    for info in images:
        row = log_rows.get(Path(info.name).name)
        geodetic_fix = (row.lat, row.lon, row.alt_m) if row else info.gps
        if geodetic_fix is not None:
            geodetic[info.name] = geodetic_fix
        times[info.name] = row.time.replace(tzinfo=None) if row else info.time
    ref = _reference(reference, list(geodetic.values())) if geodetic else None
    enu = {n: wgs84_to_enu(ref, np.array(f)) for n, f in geodetic.items()} if ref else {}
    shots = [Shot(i.name, times[i.name], enu.get(i.name), thumbnails[i.name]) for i in images]
    grids = [(i.width, i.height) for i in images]
    _warn_mixed_sizes(images, log)
    if images and not geodetic:
        log.warning("frames: none of the %d images has a GPS position (no EXIF GPS%s): the model will not be "
                    "georegistered unless ground control points are given", len(images),
                    ", no flight log row" if flight_log else ", no flight log given")
    # A burst is one camera at one stop: a shot of another pixel grid never joins it, nor is judged against it.
    bursts = []
    for burst in group_bursts(shots, settings.burst_gap_s, settings.burst_move_m, settings.burst_max_change):
        for grid in dict.fromkeys(grids[i] for i in burst):
            bursts.append([i for i in burst if grids[i] == grid])
    selection = select_sharpest([scores[i.name] for i in images], bursts, settings.blur_ratio, grids=grids)
    write_scores_csv(out_dir / "sharpness.csv", [i.name for i in images], [scores[i.name] for i in images],
                     selection)
    images_dir = out_dir / FRAME_IMAGES
    images_dir.mkdir(exist_ok=True)
    frames = []
    for info, keep in zip(images, selection.keep, strict=True):
        if not keep:
            continue
        name = _link_or_convert(info, images_dir)
        position = enu.get(info.name)
        stamp = times[info.name]
        frames.append(Frame(name, info.width, info.height, "|".join(map(str, info.camera_key)), _exif_focal_px(info),
                            *(position.tolist() if position is not None else (None, None, None)),
                            stamp.isoformat() if stamp else ""))
    stats = {"inputs": len(images) + len(collection.skipped), "readable": len(images),
             "skipped": [{"file": n, "reason": r} for n, r in collection.skipped], "bursts": len(bursts),
             "selected": len(frames), "blurred": sum("blurred" in r for r in selection.reasons),
             "positions": "flight_log" if log_rows else ("exif" if geodetic else "none"), "reference": ref}
    return frames, stats


def _warn_mixed_sizes(images: list[ImageInfo], log: logging.Logger) -> None:
    """One warning where the images are of several pixel sizes: each size is its own camera in SfM, and its
    sharpness is judged against its own size (a 640x480 shot among 1000x750 ones was once dropped as blurred)."""
    by_size: dict[tuple[int, int], list[str]] = {}
    for info in images:
        by_size.setdefault((info.width, info.height), []).append(info.name)
    if len(by_size) < 2:
        return
    common = max(by_size, key=lambda size: len(by_size[size]))
    others = "; ".join(f"{len(names)} at {w}x{h} ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
                       for (w, h), names in by_size.items() if (w, h) != common)
    log.warning("frames: mixed image sizes: %d at %dx%d, %s; each size is taken as a camera of its own",
                len(by_size[common]), *common, others)


@dataclass(frozen=True)
class _Skip:
    file: str
    reason: str


@dataclass(frozen=True)
class _KeyframeRow:
    frame: int
    time_s: float
    score: float
    keyframe: bool
    reason: str


def _video_positions(video: Path, flight_log: Path | None, srt: Path | None, times_s: np.ndarray,
                     names: list[str], reference: dict[str, float] | None) -> tuple[dict[str, np.ndarray], dict | None]:
    """ENU fixes of video frames: SRT blocks by time, or flight-log rows by frame name or by time."""
    if srt is not None:
        fixes = [f for f in parse_srt(srt) if f.alt_m is not None]
        if not fixes:
            raise UserError(f"{srt}: the subtitle fixes carry no altitude")
        fix_t = np.array([(f.start_s + f.end_s) / 2 for f in fixes])
        lla = interpolate_fixes(times_s, fix_t, np.array([[f.lat, f.lon, f.alt_m] for f in fixes]))
    elif flight_log is not None:
        rows = read_flight_log(flight_log)
        by_name = {Path(r.image).name: r for r in rows if r.image}
        if all(n in by_name for n in names):
            lla = np.array([[by_name[n].lat, by_name[n].lon, by_name[n].alt_m] for n in names])
        else:
            start = rows[0].time
            fix_t = np.array([(r.time - start).total_seconds() for r in rows])
            lla = interpolate_fixes(times_s, fix_t, np.array([[r.lat, r.lon, r.alt_m] for r in rows]))
    else:
        return {}, None
    ref = _reference(reference, [tuple(v) for v in lla])
    return {n: wgs84_to_enu(ref, v) for n, v in zip(names, lla, strict=True)}, ref


def _pick_video_frames(video: Path, images_dir: Path, settings: FramesOptions) -> tuple[list[_KeyframeRow],
                                                                                      dict[int, float]]:
    """Sample the video, drop blurred frames, keep keyframes (or a uniform sample), written into ``images_dir``.
    Returns a row per sampled frame (kept or not, and why) and the kept frames' times by index."""
    selector = KeyframeSelector(settings.keyframes)
    uniform = settings.video_selection == "uniform"
    wanted: set[int] | None = None
    if uniform:
        sampled = sampled_indices(frame_count(video), video_fps(video), settings.video_rate_hz)
        count = settings.uniform_count or len(sampled)
        wanted = {sampled[round(i)] for i in np.linspace(0, len(sampled) - 1, min(count, len(sampled)))}
    rows: list[_KeyframeRow] = []
    recent: list[float] = []
    pending: dict[int, tuple[float, np.ndarray]] = {}
    kept: dict[int, float] = {}
    for frame in sample_video(video, settings.video_rate_hz):
        gray = to_gray8(frame.pixels)
        score = laplacian_variance(gray)
        recent = [*recent[-14:], score]
        if uniform:
            keep = frame.index in wanted
            rows.append(_KeyframeRow(frame.index, frame.time_s, score, keep, "uniform sample" if keep else ""))
            if keep:
                kept[frame.index] = frame.time_s
                cv2.imwrite(str(images_dir / frame.name), cv2.cvtColor(frame.pixels, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 95])
            continue
        if len(recent) > 3 and score < settings.blur_ratio * float(np.median(recent)):
            rows.append(_KeyframeRow(frame.index, frame.time_s, score, False,
                                     f"blurred ({score:.1f} < {settings.blur_ratio} x median {np.median(recent):.1f})"))
            continue
        before = set(selector.keyframes)
        decision = selector.add(frame.index, gray)
        rows.append(_KeyframeRow(frame.index, frame.time_s, score, decision.keyframe, decision.reason))
        pending[frame.index] = (frame.time_s, frame.pixels)
        for index in set(selector.keyframes) - before:
            time_s, pixels = pending[index]
            if index != frame.index:  # a previous frame promoted: fix its logged row
                row = next(r for r in rows if r.frame == index)
                rows[rows.index(row)] = _KeyframeRow(index, row.time_s, row.score, True,
                                                     selector.decisions[-2].reason)
            kept[index] = time_s
            cv2.imwrite(str(images_dir / f"frame_{index:06d}.jpg"), cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])
        pending = {frame.index: pending[frame.index]}
    return rows, kept


def select_video(video: Path, out_dir: Path, settings: FramesOptions, reference: dict[str, float] | None,
                 flight_log: Path | None, srt: Path | None, log: logging.Logger) -> tuple[list[Frame], dict]:
    """Video: sample at ``video_rate_hz``, drop blurred frames, keep keyframes (or a uniform sample)."""
    images_dir = out_dir / FRAME_IMAGES
    images_dir.mkdir(exist_ok=True)
    rows, kept = _pick_video_frames(video, images_dir, settings)
    write_rows(out_dir / "keyframes.csv", rows)
    names = [f"frame_{i:06d}.jpg" for i in sorted(kept)]
    positions, ref = _video_positions(video, flight_log, srt, np.array([kept[i] for i in sorted(kept)]), names,
                                      reference)
    height, width = imread(images_dir / names[0], cv2.IMREAD_GRAYSCALE).shape if names else (0, 0)
    frames = []
    for index, name in zip(sorted(kept), names, strict=True):
        position = positions.get(name)
        frames.append(Frame(name, width, height, f"video|{width}|{height}", None,
                            *(position.tolist() if position is not None else (None, None, None)),
                            f"{kept[index]:.3f}"))
    stats = {"inputs": len(rows), "video": str(video), "selected": len(frames), "selection": settings.video_selection,
             "blurred": sum(r.reason.startswith("blurred") for r in rows),
             "positions": "srt" if srt else ("flight_log" if flight_log else "none"), "reference": ref}
    log.info("video: %d of %d sampled frames kept (%s)", len(frames), len(rows), settings.video_selection)
    return frames, stats
