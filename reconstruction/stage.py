"""The ``frames`` and ``sfm`` stages as plain functions, with their options (the pipeline wires them).

``frames/`` holds the selected images and why (see :mod:`reconstruction.frames`);
``sfm/`` holds ``database.db``, the georegistered binary model in ``model/`` and
``stats.json`` (``towerscan.sfm-stats/1``, CONTRACTS.md).
"""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pycolmap
from pydantic import ConfigDict, Field

from core.atomic import write_json_atomic
from core.errors import UserError
from core.workspace import FRAME_IMAGES, SELECTED_CSV, SFM_MODEL, STATS_JSON, StageFiles
from geometry.geodesy import wgs84_to_enu
from geometry.specs import CameraSpec, StructureSpec
from reconstruction.chunks import join_model
from reconstruction.frames import Frame, FramesOptions, read_selected, select_images, select_video, write_rows
from reconstruction.georegister import ControlPoint, GeoOptions, Georegistration, georegister, triangulate
from reconstruction.mapping import CameraPrior, SfmOptions, model_gsd_m
from reconstruction.sfm import run_sfm
from reconstruction.sidecars import read_gcp_list

SFM_STATS_SCHEMA = "towerscan.sfm-stats/1"
FRAMES_STATS_SCHEMA = "towerscan.frames-stats/1"


class SfmStageOptions(SfmOptions, GeoOptions):
    """Options of the ``sfm`` stage (``stages: {sfm: ...}``): the mapping's, the georegistration's, and
    what to do with the models the mapping leaves."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    use_structure: bool = True
    """Fit the job's structure (design radius or width) to tighten scale and tilt."""
    join_models: bool = True
    """When mapping leaves several models (a pier's faces the matcher could not link across a corner),
    georegister each on its own and join those that fit (residual within ``max_residual_m``) into the
    kept model's ENU frame. Nothing but the GPS (and the structure) ties them: see ``joined_models``."""
    join_min_images: Annotated[int, Field(ge=3)] = 6
    """Smallest other model joined: GPS over fewer images places it too loosely."""


def camera_prior(frame: Frame, spec: CameraSpec | None) -> CameraPrior:
    """The job's calibrated camera when its aspect matches the image (scaled to it), else EXIF, else a guess."""
    if spec is not None:
        camera = spec.to_camera()
        if abs(camera.width_px / camera.height_px - frame.width / frame.height) < 0.01 * frame.width / frame.height:
            factor = frame.width / camera.width_px
            return CameraPrior(frame.width, frame.height, camera.fx_px * factor, camera.fy_px * factor, True)
    focal = frame.focal_px or 1.2 * max(frame.width, frame.height)  # COLMAP's own default guess
    return CameraPrior(frame.width, frame.height, focal, focal, False)


def select_frames(out_dir: Path, options: FramesOptions, images: list[Path], video: Path | None,
                  flight_log: Path | None, srt: Path | None, reference: dict | None,
                  log: logging.Logger) -> list[Path]:
    """Select the frames of the images (or of the video) into ``out_dir`` (see :mod:`reconstruction.frames`)."""
    begin = time.perf_counter()
    if video is not None:
        frames, stats = select_video(video, out_dir, options, reference, flight_log, srt, log)
    else:
        frames, stats = select_images(images, out_dir, options, reference, flight_log, log)
    if len(frames) < 3:
        skipped = "; ".join(f"{s['file']}: {s['reason']}" for s in stats.get("skipped", [])[:5])
        source = video or ", ".join(map(str, images))
        raise UserError(f"{source}: {len(frames)} usable image(s) of {stats['inputs']}, SfM needs at least 3"
                        + (f" (skipped {skipped})" if skipped else ""))
    write_rows(out_dir / SELECTED_CSV, frames)
    stats.update(schema=FRAMES_STATS_SCHEMA, timings_s={"total": round(time.perf_counter() - begin, 3)})
    write_json_atomic(out_dir / STATS_JSON, stats)
    log.info("frames: %d selected of %d", len(frames), stats["inputs"])
    return sorted(p for p in out_dir.rglob("*") if p.is_file() or p.is_symlink())


def _control_points(gcp_file: Path, reconstruction: pycolmap.Reconstruction,
                    reference: dict[str, float] | None) -> list[ControlPoint]:
    """GCPs seen in at least two registered images, triangulated from their pixel rays."""
    if reference is None:
        raise UserError(f"{gcp_file}: ground control points need the structure's reference (or GPS) for ENU")
    by_name = {Path(img.name).name: img for img in reconstruction.images.values() if img.has_pose}
    points: dict[str, tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]] = {}
    for obs in read_gcp_list(gcp_file):
        image = by_name.get(Path(obs.image).name)
        if image is None:
            continue
        camera = reconstruction.cameras[image.camera_id]
        ray_cam = np.append(camera.cam_from_img(np.array(obs.pixel, dtype=float)), 1.0)
        rotation = image.cam_from_world().rotation.matrix()
        world = wgs84_to_enu(reference, np.array([obs.lat, obs.lon, obs.alt_m]))
        entry = points.setdefault(obs.name, (world, [], []))
        entry[1].append(image.projection_center())
        entry[2].append(rotation.T @ ray_cam)
    return [ControlPoint(name, world, triangulate(np.array(c), np.array(d)))
            for name, (world, c, d) in points.items() if len(c) >= 2]


def _model_stats(reconstruction: pycolmap.Reconstruction) -> tuple[np.ndarray, float, float]:
    """Points for the structure fit (tracks of 3+ views under 2 px), mean error and mean track length."""
    points = np.array([p.xyz for p in reconstruction.points3D.values() if p.track.length() >= 3 and p.error < 2.0])
    return (points.reshape(-1, 3), float(reconstruction.compute_mean_reprojection_error()),
            float(reconstruction.compute_mean_track_length()))


def _centres(model: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    """Image name -> camera centre of the registered images of a model."""
    return {img.name: img.projection_center() for img in model.images.values() if img.has_pose}


def _refined_apart(kept: pycolmap.Reconstruction, model: pycolmap.Reconstruction) -> int | None:
    """The id of a camera both models hold with different intrinsics (mapping refined them apart), or None."""
    for camera_id, camera in model.cameras.items():
        if kept.exists_camera(camera_id) and not np.allclose(kept.cameras[camera_id].params, camera.params,
                                                             rtol=1e-9, atol=1e-9):
            return int(camera_id)
    return None


def _join_other_models(reconstruction: pycolmap.Reconstruction, others: list[pycolmap.Reconstruction],
                       positions: dict[str, np.ndarray], structure: Any, geo_options: GeoOptions,
                       min_images: int, log: Any) -> list[dict[str, Any]]:
    """Georegister each other model on its own and join into ``reconstruction`` (ENU) the ones that fit.

    Returns one report per model tried: its images, its georegistration and whether it was joined.
    """
    reports = []
    for model in others:
        centres = _centres(model)
        located = sum(name in positions for name in centres)
        report: dict[str, Any] = {"images": len(centres), "joined": False}
        if len(centres) < min_images or located < 3:
            report["reason"] = f"{len(centres)} images, {located} with positions"
            reports.append(report)
            continue
        differing = _refined_apart(reconstruction, model)
        if differing is not None:
            # Its images would take the kept model's intrinsics (the camera ids are the database's).
            report["reason"] = f"camera {differing} was refined apart in the two models; not joined"
            reports.append(report)
            continue
        geo = georegister(centres, positions, _model_stats(model)[0], structure=structure, options=geo_options)
        report["georegistration"] = geo.to_stats()
        if geo.residual_rms_m is not None and geo.residual_rms_m <= geo_options.max_residual_m:
            model.transform(pycolmap.Sim3d(geo.transform.matrix()))
            report["joined"] = True
            report["names"] = join_model(reconstruction, model)
            log.warning("sfm: a second model of %d images joined by its own georegistration (%s, residual "
                        "%.3f m): nothing but the positions ties it to the kept one", len(centres), geo.method,
                        geo.residual_rms_m)
        else:
            report["reason"] = geo.reason
        reports.append(report)
    return reports


def map_frames(frames_dir: Path, out_dir: Path, options: SfmStageOptions, camera: CameraSpec | None,
               structure: StructureSpec | None, gcp: Path | None, log: logging.Logger) -> list[Path]:
    """SfM of the frames stage's selection, georegistration into ENU, ``sfm/stats.json``."""
    frames = read_selected(frames_dir / SELECTED_CSV)
    frames_stats = StageFiles(frames_dir).read_stats()
    names = [f.name for f in frames]
    cameras = {f.name: camera_prior(f, camera) for f in frames}
    positions = {f.name: f.position for f in frames if f.position is not None}
    begin = time.perf_counter()
    result = run_sfm(frames_dir / FRAME_IMAGES, names, cameras, out_dir, positions, options,
                     ordered="video" in frames_stats)
    shutil.rmtree(out_dir / "mapper", ignore_errors=True)
    reconstruction = result.reconstruction
    if reconstruction is None:
        raise UserError(f"{frames_dir / 'images'}: no two of the {len(names)} images overlap enough to start a "
                        f"model ({result.matching} matching)")
    for note in result.notes:
        log.warning(note)
    begin_geo = time.perf_counter()
    points, _, _ = _model_stats(reconstruction)
    reference = frames_stats.get("reference")
    control = _control_points(gcp, reconstruction, reference) if gcp else []
    centres = _centres(reconstruction)
    design = structure if options.use_structure else None
    geo: Georegistration = georegister(centres, positions, points, structure=design, control=control,
                                       options=options)
    reconstruction.transform(pycolmap.Sim3d(geo.transform.matrix()))
    joined = (_join_other_models(reconstruction, result.others, positions, design, options,
                                 options.join_min_images, log)
              if options.join_models and geo.method.startswith("gps") and result.others else [])
    registered = sorted(img.name for img in reconstruction.images.values() if img.has_pose)
    unregistered = sorted(set(names) - set(registered))
    if unregistered:
        log.warning("%d image(s) not registered: %s", len(unregistered), ", ".join(unregistered[:10]))
    timings = {k: round(v, 3) for k, v in result.timings_s.items()}
    timings["georegister"] = round(time.perf_counter() - begin_geo, 3)
    model_dir = out_dir / SFM_MODEL
    model_dir.mkdir(exist_ok=True)
    reconstruction.write_binary(model_dir)
    _, mean_error, track_length = _model_stats(reconstruction)
    gsd_m = model_gsd_m(reconstruction)  # measured once, here; dense, mesh and reports read it from stats.json
    timings["total"] = round(time.perf_counter() - begin, 3)
    stats: dict[str, Any] = {
        "schema": SFM_STATS_SCHEMA, "images_in": int(frames_stats["inputs"]), "images_used": len(names),
        "registered": len(registered), "unregistered": unregistered,
        "models": 1 + len(result.other_models), "other_models": result.other_models, "joined_models": joined,
        "mean_reprojection_error_px": mean_error, "points": reconstruction.num_points3D(),
        "mean_track_length": track_length, "gsd_mm": None if gsd_m is None else gsd_m * 1000.0,
        "matching": result.matching, "mapper": result.mapper,
        "cameras": reconstruction.num_cameras(), "notes": result.notes,
        "frame": "ENU" if geo.method != "none" else "model", "origin": reference,
        "georegistration": geo.to_stats(), "timings_s": timings}
    write_json_atomic(out_dir / STATS_JSON, stats)
    if geo.method == "none":
        log.warning("sfm: not georegistered (%s): the model is in its own frame, not ENU", geo.reason)
    log.info("sfm: %d/%d registered, %.2f px, georegistration %s (metric: %s)", len(registered),
                 len(names), mean_error, geo.method, geo.metric)
    return [out_dir / "database.db", out_dir / STATS_JSON, *sorted(model_dir.iterdir())]
