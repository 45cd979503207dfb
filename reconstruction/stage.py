"""The ``frames`` and ``sfm`` stages, registered with the pipeline, and ``reconstruct`` for the CLI.

``frames/`` holds the selected images and why (see :mod:`reconstruction.frames`);
``sfm/`` holds ``database.db``, the georegistered binary model in ``model/`` and
``stats.json`` (``towerscan.sfm-stats/1``, CONTRACTS.md).
"""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pycolmap
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flightplan.geodesy import wgs84_to_enu
from flightplan.spec import CameraSpec
from pipeline.atomic import write_json_atomic
from pipeline.errors import UserError
from pipeline.job import JobSpec
from pipeline.runner import run_job
from pipeline.stages import Stage, StageContext, chain, register
from pipeline.workspace import Workspace
from reconstruction.chunks import join_model
from reconstruction.frames import Frame, FrameSettings, read_selected, select_images, select_video, write_rows
from reconstruction.georegister import ControlPoint, GeoOptions, Georegistration, georegister, triangulate
from reconstruction.keyframes import KeyframeOptions
from reconstruction.sfm import CameraPrior, SfmOptions, run_sfm
from reconstruction.sidecars import read_gcp_list

SFM_STATS_SCHEMA = "towerscan.sfm-stats/1"
FRAMES_STATS_SCHEMA = "towerscan.frames-stats/1"
Positive = Annotated[float, Field(gt=0)]


class FramesOptions(BaseModel):
    """Options of the ``frames`` stage (``stages: {frames: ...}`` in the job YAML)."""

    model_config = ConfigDict(extra="forbid")

    burst_gap_s: Positive = 2.0
    """Shots closer in time than this are one burst (with ``burst_move_m``)."""
    burst_move_m: Positive = 0.15
    """... and closer in position than this, when positions are known."""
    blur_ratio: Annotated[float, Field(ge=0, lt=1)] = 0.35
    """A burst's best shot below this fraction of its neighbours' scores is rejected as blurred."""
    video_rate_hz: Positive = 15.0
    """Video frames are sampled at this rate before keyframe selection (seed 003: ~15 fps)."""
    video_selection: Literal["keyframes", "uniform"] = "keyframes"
    uniform_count: Annotated[int, Field(ge=3)] | None = None
    """With ``uniform``: this many frames evenly over the video (default: every sampled frame)."""
    keyframe_min_interval: Annotated[int, Field(ge=1)] = 3
    keyframe_max_interval: Annotated[int, Field(ge=2)] = 60
    keyframe_ratio: Annotated[float, Field(gt=0, lt=1)] = 0.6
    keyframe_min_tracked: Annotated[int, Field(ge=8)] = 60
    keyframe_min_parallax: Annotated[float, Field(ge=0)] = 0.04

    def settings(self) -> FrameSettings:
        """The plain settings the frames module takes."""
        keyframes = KeyframeOptions(min_interval=self.keyframe_min_interval, max_interval=self.keyframe_max_interval,
                                    ratio=self.keyframe_ratio, min_tracked=self.keyframe_min_tracked,
                                    min_parallax=self.keyframe_min_parallax)
        return FrameSettings(burst_gap_s=self.burst_gap_s, burst_move_m=self.burst_move_m, blur_ratio=self.blur_ratio,
                             video_rate_hz=self.video_rate_hz, video_selection=self.video_selection,
                             uniform_count=self.uniform_count, keyframes=keyframes)


class SfmStageOptions(BaseModel):
    """Options of the ``sfm`` stage (``stages: {sfm: ...}``)."""

    model_config = ConfigDict(extra="forbid")

    matching: Literal["auto", "exhaustive", "sequential", "spatial", "spatial+sequential"] = "auto"
    """auto: exhaustive up to ``exhaustive_max_images``, else spatial with positions (and sequential too
    for video), else sequential."""
    mapper: Literal["incremental", "global"] = "incremental"
    """global (GLOMAP) is validated and falls back to incremental (FINDINGS.md)."""
    exhaustive_max_images: Annotated[int, Field(ge=3)] = 40
    sequential_overlap: Annotated[int, Field(ge=1)] = 10
    spatial_neighbours: Annotated[int, Field(ge=2)] = 20
    max_image_size: Annotated[int, Field(ge=100)] = 2000
    max_features: Annotated[int, Field(ge=100)] = 8192
    refine_distortion: bool | None = None
    """None: refine lens distortion only for cameras the job gives no calibrated spec for."""
    gps_sigma_m: Positive | None = None
    """Stated GPS accuracy (1 sigma per axis); default: estimated from the residuals."""
    gcp_sigma_m: Positive = 0.01
    use_structure: bool = True
    """Fit the job's structure (design radius or width) to tighten scale and tilt."""
    pin_axis: bool = True
    """Hold the fitted structure axis on the ENU origin (the reference is the base centre)."""
    max_scale_uncertainty: Positive = 0.003
    max_residual_m: Positive = 0.10
    seed: int = 0
    num_threads: int = -1
    """COLMAP's threads (-1: all cores). 1 makes SfM repeatable run for run, as a batch that must give
    identical results on two executors needs; threads make COLMAP's result depend on their timing."""
    chunk_height_m: Positive | None = None
    """Map vertical bands of this height separately (in parallel) and merge them; for tall structures,
    docs/scale-out.md. Needs image positions. None: map all images at once."""
    chunk_overlap_m: Annotated[float, Field(ge=0)] = 1.0
    """Height shared by consecutive bands; two or three rows of stops (below ``chunk_height_m``)."""
    chunk_workers: Annotated[int, Field(ge=1)] = 2
    """Bands mapped at once on this machine; on the Ray executor every band is a Ray task."""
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


def frames_stage(ctx: StageContext) -> list[Path]:
    """Select the frames of the job's images or video (see :mod:`reconstruction.frames`)."""
    job, out = ctx.job, ctx.out_dir
    reference = job.structure.reference.model_dump() if job.structure and job.structure.reference else None
    settings = ctx.options.settings()
    begin = time.perf_counter()
    if job.inputs.video is not None:
        frames, stats = select_video(job.inputs.video, out, settings, reference, job.inputs.flight_log,
                                     job.inputs.srt, ctx.log)
    else:
        frames, stats = select_images(job.inputs.image_dirs(), out, settings, reference, job.inputs.flight_log,
                                      ctx.log)
    if len(frames) < 3:
        skipped = "; ".join(f"{s['file']}: {s['reason']}" for s in stats.get("skipped", [])[:5])
        source = job.inputs.video or ", ".join(map(str, job.inputs.image_dirs()))
        raise UserError(f"{source}: {len(frames)} usable image(s) of {stats['inputs']}, SfM needs at least 3"
                        + (f" (skipped {skipped})" if skipped else ""))
    write_rows(out / "selected.csv", frames)
    stats.update(schema=FRAMES_STATS_SCHEMA, timings_s={"total": round(time.perf_counter() - begin, 3)})
    write_json_atomic(out / "stats.json", stats)
    ctx.log.info("frames: %d selected of %d", len(frames), stats["inputs"])
    return sorted(p for p in out.rglob("*") if p.is_file() or p.is_symlink())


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


def sfm_stage(ctx: StageContext) -> list[Path]:
    """SfM of the selected frames, georegistration into ENU, ``sfm/stats.json``."""
    options: SfmStageOptions = ctx.options
    frames_dir = ctx.upstream("frames")
    frames = read_selected(frames_dir / "selected.csv")
    frames_stats = json.loads((frames_dir / "stats.json").read_text(encoding="utf-8"))
    names = [f.name for f in frames]
    cameras = {f.name: camera_prior(f, ctx.job.camera) for f in frames}
    positions = {f.name: f.position for f in frames if f.position is not None}
    begin = time.perf_counter()
    result = run_sfm(frames_dir / "images", names, cameras, ctx.out_dir, positions,
                     SfmOptions(matching=options.matching, mapper=options.mapper,
                                exhaustive_max_images=options.exhaustive_max_images,
                                sequential_overlap=options.sequential_overlap,
                                spatial_neighbours=options.spatial_neighbours, max_image_size=options.max_image_size,
                                max_features=options.max_features, refine_distortion=options.refine_distortion,
                                seed=options.seed, num_threads=options.num_threads,
                                chunk_height_m=options.chunk_height_m, chunk_overlap_m=options.chunk_overlap_m,
                                chunk_workers=options.chunk_workers), ordered="video" in frames_stats)
    shutil.rmtree(ctx.out_dir / "mapper", ignore_errors=True)
    reconstruction = result.reconstruction
    if reconstruction is None:
        raise UserError(f"{frames_dir / 'images'}: no two of the {len(names)} images overlap enough to start a "
                        f"model ({result.matching} matching)")
    for note in result.notes:
        ctx.log.warning(note)
    begin_geo = time.perf_counter()
    points, _, _ = _model_stats(reconstruction)
    reference = frames_stats.get("reference")
    control = _control_points(ctx.job.inputs.gcp, reconstruction, reference) if ctx.job.inputs.gcp else []
    centres = _centres(reconstruction)
    structure = ctx.job.structure if options.use_structure else None
    geo_options = GeoOptions(gps_sigma_m=options.gps_sigma_m, gcp_sigma_m=options.gcp_sigma_m,
                             max_scale_uncertainty=options.max_scale_uncertainty,
                             max_residual_m=options.max_residual_m, pin_axis=options.pin_axis, seed=options.seed)
    geo: Georegistration = georegister(centres, positions, points, structure=structure, control=control,
                                       options=geo_options)
    reconstruction.transform(pycolmap.Sim3d(geo.transform.matrix()))
    joined = (_join_other_models(reconstruction, result.others, positions, structure, geo_options,
                                 options.join_min_images, ctx.log)
              if options.join_models and geo.method.startswith("gps") and result.others else [])
    registered = sorted(img.name for img in reconstruction.images.values() if img.has_pose)
    unregistered = sorted(set(names) - set(registered))
    if unregistered:
        ctx.log.warning("%d image(s) not registered: %s", len(unregistered), ", ".join(unregistered[:10]))
    timings = {k: round(v, 3) for k, v in result.timings_s.items()}
    timings["georegister"] = round(time.perf_counter() - begin_geo, 3)
    model_dir = ctx.out_dir / "model"
    model_dir.mkdir(exist_ok=True)
    reconstruction.write_binary(model_dir)
    _, mean_error, track_length = _model_stats(reconstruction)
    timings["total"] = round(time.perf_counter() - begin, 3)
    stats: dict[str, Any] = {
        "schema": SFM_STATS_SCHEMA, "images_in": int(frames_stats["inputs"]), "images_used": len(names),
        "registered": len(registered), "unregistered": unregistered,
        "models": 1 + len(result.other_models), "other_models": result.other_models, "joined_models": joined,
        "mean_reprojection_error_px": mean_error, "points": reconstruction.num_points3D(),
        "mean_track_length": track_length, "matching": result.matching, "mapper": result.mapper,
        "cameras": reconstruction.num_cameras(), "notes": result.notes,
        "frame": "ENU" if geo.method != "none" else "model", "origin": reference,
        "georegistration": geo.to_stats(), "timings_s": timings}
    write_json_atomic(ctx.out_dir / "stats.json", stats)
    ctx.log.info("sfm: %d/%d registered, %.2f px, georegistration %s (metric: %s)", len(registered),
                 len(names), mean_error, geo.method, geo.metric)
    return [ctx.out_dir / "database.db", ctx.out_dir / "stats.json", *sorted(model_dir.iterdir())]


FRAMES = register(Stage("frames", FramesOptions, frames_stage))
SFM = register(Stage("sfm", SfmStageOptions, sfm_stage, reads_inputs=False))

RECONSTRUCTION_STAGES = ("frames", "sfm", "dense", "mesh")


def reconstruct(images: Path | list[Path], workspace_dir: Path, structure: dict | None = None,
                camera: dict | str | None = None, flight_log: Path | None = None, srt: Path | None = None,
                gcp: Path | None = None, stages: dict[str, dict] | None = None,
                until: str | None = None) -> dict[str, Any]:
    """``towerscan reconstruct IMAGES/ -w WORK/``: frames -> mesh (every reconstruction stage registered).

    ``images``: a folder, a list of folders or a video file; ``structure`` / ``camera``:
    as in the job YAML (a dict, or a preset name for the camera). Returns the manifest.
    """
    sources = images if isinstance(images, list) else [images]
    video = len(sources) == 1 and Path(sources[0]).is_file()
    inputs: dict[str, Any] = {"video": str(sources[0])} if video else {"images": [str(p) for p in sources]}
    if flight_log:
        inputs["flight_log"] = str(flight_log)
    if srt:
        inputs["srt"] = str(srt)
    if gcp:
        inputs["gcp"] = str(gcp)
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(workspace_dir).resolve().name).lstrip("_.-") or "job"
    document = {"name": name, "inputs": inputs, "stages": stages or {}}
    if structure is not None:
        document["structure"] = structure
    if camera is not None:
        document["camera"] = camera
    try:
        job = JobSpec.model_validate(document, context={"base_dir": Path.cwd()})
    except ValidationError as err:
        first = err.errors()[0]
        raise UserError(f"reconstruct: {'.'.join(map(str, first['loc']))}: {first['msg']}") from err
    registered = [s.name for s in chain() if s.name in RECONSTRUCTION_STAGES]
    return run_job(job, Workspace(Path(workspace_dir)), until=until or registered[-1])
