"""Chunked SfM of a tall structure: vertical bands mapped in parallel, then merged into one model.

A 130 m tower flown in 700 rows is one long, thin strip of images: incremental mapping
of all of it at once costs time superlinear in the image count (every global bundle
adjustment grows with the model) and runs on one machine. Here the images are split
into vertical bands by the height of their GPS / flight-log positions (:func:`plan_chunks`),
consecutive bands sharing the rows within ``overlap_m``. Features and matches stay global,
written once into the shared database by :func:`reconstruction.sfm.run_sfm`. Each band gets
a database of its own holding only what the mapper reads for its images (keypoints and
verified geometries, no descriptors: :func:`write_chunk_database`), because COLMAP opens a
database read-write and writes its schema on opening: two bands opening the shared one at
once failed with "database is locked" (COLMAP's own comment: a database must not be opened
by several processes at once). The bands are then mapped alone (:func:`map_chunk`), as
processes here or Ray tasks on a cluster (:func:`core.fanout.fan_out`).

:func:`merge_chunks` grows one model from the band with the most registered images:
the next band is the one sharing the most registered images with the model so far; it is
aligned by a robust similarity over those shared cameras, its other images join with the
transformed poses, and once every band has joined the points are triangulated again from
the shared database with the poses fixed and one global bundle adjustment refines everything.
A band sharing fewer than :data:`MIN_SHARED` registered images with the rest cannot be
aligned; it is reported and its images count as unregistered.
"""

from __future__ import annotations

import math
import os
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from core.errors import UserError
from core.fanout import fan_out
from reconstruction.mapping import SfmOptions, incremental_options, validate_model
from reconstruction.similarity import Similarity, ransac_similarity

MIN_SHARED = 3
"""Registered images two bands must share to be aligned (a similarity needs three points)."""
INLIER_FRACTION = 0.02
"""RANSAC inlier distance as a fraction of the shared cameras' spread: the bands' own models agree
to ~0.05 % on the simulated sections, so 2 % only rejects a mis-registered camera."""
CHUNK_MEMORY_BYTES = 512 * 2**20
"""Ray memory request of one band: this base plus ``CHUNK_MEMORY_PER_IMAGE`` per image of the largest band."""
CHUNK_MEMORY_PER_IMAGE = 4 * 2**20
"""Measured 0.57 MiB per image over a 140 MiB process at 1,100 keypoints per image (the benchmark);
scaled to the 8,192 keypoints ``max_features`` allows and rounded up (docs/scale-out.md)."""


def plan_chunks(heights_m: dict[str, float], chunk_height_m: float, overlap_m: float) -> list[list[str]]:
    """Vertical bands of at most ``chunk_height_m`` over the image heights, consecutive bands sharing ``overlap_m``.

    The span from the lowest to the highest image is cut into the fewest bands of equal
    height (at most ``chunk_height_m``) that overlap by exactly ``overlap_m``; an image
    belongs to every band whose closed interval holds its height, so each image is in at
    least one band and the images in an overlap are in both. A span within one band gives
    one chunk; bands holding no image are dropped. Names are sorted in each chunk.
    """
    if chunk_height_m <= 0:
        raise UserError(f"sfm.chunk_height_m: must be positive, got {chunk_height_m}")
    if overlap_m < 0 or overlap_m >= chunk_height_m:
        raise UserError(f"sfm.chunk_overlap_m: {overlap_m} m must be at least 0 and below "
                        f"sfm.chunk_height_m ({chunk_height_m} m), or consecutive bands would not advance")
    if not heights_m:
        return []
    low, high = min(heights_m.values()), max(heights_m.values())
    span = high - low
    if span <= chunk_height_m:
        return [sorted(heights_m)]
    count = math.ceil((span - overlap_m) / (chunk_height_m - overlap_m) - 1e-9)
    stride = (span - overlap_m) / count
    tolerance = 1e-9 * max(1.0, abs(high))  # keeps an image exactly on a band edge in that band
    chunks = []
    for index in range(count):
        bottom = low + index * stride
        top = high if index == count - 1 else bottom + stride + overlap_m
        names = sorted(n for n, h in heights_m.items() if bottom - tolerance <= h <= top + tolerance)
        if names:
            chunks.append(names)
    return chunks


def chunk_threads(num_threads: int, workers: int, chunks: int) -> int:
    """COLMAP threads per band: the cores (or ``num_threads``) shared by the bands mapped at once."""
    cores = (os.cpu_count() or 1) if num_threads <= 0 else num_threads
    return max(1, cores // max(1, min(workers, chunks)))


@dataclass(frozen=True)
class ChunkTask:
    """Everything :func:`map_chunk` needs, picklable for a process pool or Ray."""

    index: int
    database: Path
    image_dir: Path
    names: tuple[str, ...]
    out_dir: Path
    options: SfmOptions
    refine_focal: bool
    refine_distortion: bool
    num_threads: int


@dataclass(frozen=True)
class ChunkResult:
    """What one band's mapping produced; the model itself stays on disk in ``model_dir``."""

    index: int
    names: tuple[str, ...]
    model_dir: Path | None
    """The band's largest model (COLMAP's ``models/<k>/``); None when no model started."""
    registered: tuple[str, ...]
    other_models: tuple[int, ...]
    """Registered-image counts of the band's other models."""
    seconds: float
    peak_rss_mib: float
    """Peak resident memory of the process that mapped it (a pool process may have mapped others before)."""


def write_chunk_database(source: Path, target: Path, names: list[str]) -> None:
    """A database for the mapping of ``names``: their cameras, rigs, frames, images, keypoints, pose priors and
    the verified geometries among them, with the ids of ``source`` (the merge relies on them being shared).

    Mapping it gives the same model as mapping ``source`` restricted to ``names`` (checked on the
    simulated section: identical centres); it is ~15x smaller, without descriptors and raw matches.
    """
    target.unlink(missing_ok=True)
    wanted = set(names)
    with pycolmap.Database.open(source) as src, pycolmap.Database.open(target) as dst, \
            pycolmap.DatabaseTransaction(dst):
        images = [image for image in src.read_all_images() if image.name in wanted]
        ids = {image.image_id for image in images}
        for rig in src.read_all_rigs():
            dst.write_rig(rig, use_rig_id=True)
        for camera in src.read_all_cameras():
            dst.write_camera(camera, use_camera_id=True)
        for frame in src.read_all_frames():  # before the images: COLMAP checks an image's frame holds it
            if any(data_id.id in ids for data_id in frame.data_ids):
                dst.write_frame(frame, use_frame_id=True)
        for image in images:
            dst.write_image(image, use_image_id=True)
            dst.write_keypoints(image.image_id, src.read_keypoints(image.image_id))
        for prior in src.read_all_pose_priors():
            if prior.corr_data_id.id in ids:
                dst.write_pose_prior(prior)
        pair_ids, _ = src.read_two_view_geometry_num_inliers()  # ids only: the blobs are read per pair
        for pair_id in pair_ids:
            first, second = pycolmap.pair_id_to_image_pair(pair_id)
            if first in ids and second in ids:
                dst.write_two_view_geometry(first, second, src.read_two_view_geometry(first, second))


def peak_rss_mib() -> float:
    """This process's peak resident memory in MiB.

    Linux's VmHWM, not ``ru_maxrss``: the latter survives exec, so a process spawned from a large
    parent reports the parent's size (the benchmark's mapping processes all read 556 MiB).
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def map_chunk(task: ChunkTask) -> ChunkResult:
    """Incremental mapping of one band on its own database; runs in a worker process or a Ray task."""
    begin = time.perf_counter()
    pycolmap.set_random_seed(task.options.seed)  # a fresh process: seed it as run_sfm seeds its own
    task.out_dir.mkdir(parents=True, exist_ok=True)
    pipeline = incremental_options(task.options, task.refine_focal, task.refine_distortion,
                                   num_threads=task.num_threads, image_names=list(task.names))
    models = pycolmap.incremental_mapping(task.database, task.image_dir, task.out_dir, options=pipeline)
    ranked = sorted(models.items(), key=lambda item: item[1].num_reg_images(), reverse=True)
    best = ranked[0] if ranked else None
    registered = tuple(sorted(img.name for img in best[1].images.values() if img.has_pose)) if best else ()
    return ChunkResult(task.index, task.names, task.out_dir / str(best[0]) if best else None, registered,
                       tuple(r.num_reg_images() for _, r in ranked[1:]), time.perf_counter() - begin,
                       peak_rss_mib())


def map_chunks(database: Path, image_dir: Path, chunks: list[list[str]], out_dir: Path, options: SfmOptions,
               refine_focal: bool, refine_distortion: bool) -> list[ChunkResult]:
    """Map every band (``out_dir/chunk_<k>/``), ``options.chunk_workers`` at once or as Ray tasks.

    The band databases are written here, one after the other, before any band is mapped: the shared
    database is only ever open in this process.
    """
    threads = chunk_threads(options.num_threads, options.chunk_workers, len(chunks))
    tasks = []
    for k, names in enumerate(chunks):
        folder = out_dir / f"chunk_{k}"
        folder.mkdir(parents=True, exist_ok=True)
        write_chunk_database(database, folder / "database.db", names)
        tasks.append(ChunkTask(k, folder / "database.db", image_dir, tuple(names), folder / "models", options,
                               refine_focal, refine_distortion, threads))
    largest = max(len(names) for names in chunks)
    return fan_out(map_chunk, tasks, workers=options.chunk_workers, name="sfm-chunk",
                   memory_bytes=CHUNK_MEMORY_BYTES + CHUNK_MEMORY_PER_IMAGE * largest)


@dataclass
class MergeResult:
    """The merged model and how each band joined it."""

    reconstruction: pycolmap.Reconstruction | None
    merged: list[int]
    """Band indices in the order they joined."""
    unmerged: list[int]
    """Bands with a model that shared too few registered images with the rest."""
    alignments: dict[int, dict[str, float]] = field(default_factory=dict)
    """Per joined band (not the first): shared images, RANSAC inliers, relative rms of the fit."""
    notes: list[str] = field(default_factory=list)


def _centres_and_axes(model: pycolmap.Reconstruction, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres and optical axes (unit, world frame) of ``names`` in ``model``."""
    images = [model.find_image_with_name(name) for name in names]
    return (np.array([image.projection_center() for image in images]),
            np.array([image.viewing_direction() for image in images]))


def _align(model: pycolmap.Reconstruction, merged: pycolmap.Reconstruction, shared: list[str],
           seed: int) -> tuple[Similarity, dict[str, float]] | None:
    """Robust similarity taking ``model`` onto ``merged`` by the images of ``shared``, or None when they disagree.

    Two points per shared image: its centre and a point ahead of it on its optical axis. The
    point ahead keeps the fit determined when the shared cameras are nearly collinear (one column
    of a narrow strip), where centres alone leave the rotation about their line free. It must be
    the same physical point in both models, so its distance is set in the merged model's units
    and converted by the scale between the models, taken robustly first as the median ratio of
    the centres' pairwise distances (a mis-registered camera spoils only its own pairs).
    """
    source_centres, source_axes = _centres_and_axes(model, shared)
    target_centres, target_axes = _centres_and_axes(merged, shared)
    first, second = np.triu_indices(len(shared), 1)
    source_distances = np.linalg.norm(source_centres[first] - source_centres[second], axis=1)
    target_distances = np.linalg.norm(target_centres[first] - target_centres[second], axis=1)
    usable = (source_distances > 0) & (target_distances > 0)
    if not usable.any():
        return None
    scale = float(np.median(target_distances[usable] / source_distances[usable]))
    reach = float(np.median(target_distances[usable]))
    source = np.vstack([source_centres, source_centres + (reach / scale) * source_axes])
    target = np.vstack([target_centres, target_centres + reach * target_axes])
    spread = float(np.sqrt(np.mean(np.sum((target - target.mean(axis=0)) ** 2, axis=1))))
    fit = ransac_similarity(source, target, threshold_m=INLIER_FRACTION * spread, seed=seed)
    # An image counts when both its points agree.
    inliers = int(np.sum(fit.inliers[:len(shared)] & fit.inliers[len(shared):]))
    if inliers < max(MIN_SHARED, len(shared) // 2):
        return None
    return fit.transform, {"shared": len(shared), "inliers": inliers, "rms_relative": fit.rms_m / spread}


def _add_images(merged: pycolmap.Reconstruction, model: pycolmap.Reconstruction, skip: set[str]) -> list[str]:
    """Copy the registered images of ``model`` (already transformed) not in ``skip`` into ``merged``, points dropped.

    Image, frame, camera and rig ids are the shared database's in every band (and in every
    model of one mapping), so they carry over.
    """
    added = []
    for image in model.images.values():
        if not image.has_pose or image.name in skip:
            continue
        if not merged.exists_camera(image.camera_id):
            merged.add_camera(model.cameras[image.camera_id])
        source_frame = model.frames[image.frame_id]
        if not merged.exists_rig(source_frame.rig_id):
            merged.add_rig(model.rigs[source_frame.rig_id])
        frame = pycolmap.Frame()
        frame.frame_id, frame.rig_id = source_frame.frame_id, source_frame.rig_id
        frame.add_data_id(image.data_id)
        frame.rig_from_world = source_frame.rig_from_world
        merged.add_frame(frame)
        copy = pycolmap.Image(name=image.name, keypoints=np.array([p.xy for p in image.points2D]).reshape(-1, 2),
                              camera_id=image.camera_id, image_id=image.image_id)
        copy.frame_id = frame.frame_id
        merged.add_image(copy)
        merged.register_frame(frame.frame_id)
        added.append(image.name)
    return added


def join_model(merged: pycolmap.Reconstruction, model: pycolmap.Reconstruction) -> list[str]:
    """Add a disjoint ``model`` of the same database (already in ``merged``'s frame) with its points.

    For models that share no image (two faces of a pier the mapper could not link), so
    nothing ties them but the frame both were brought into; no bundle adjustment joins them.
    Returns the names of the images added.
    """
    added = _add_images(merged, model, {img.name for img in merged.images.values()})
    for point in model.points3D.values():
        merged.add_point3D(point.xyz, point.track, point.color)
    return added


def _grow(results: list[ChunkResult], seed: int) -> MergeResult:
    """Merge the band models into the largest one by their shared cameras (poses only, no points yet)."""
    with_model = [r for r in results if r.model_dir is not None and len(r.registered) >= MIN_SHARED]
    if not with_model:
        return MergeResult(None, [], [], notes=["chunked mapping: no band produced a model"])
    first = max(with_model, key=lambda r: (len(r.registered), -r.index))
    merged = pycolmap.Reconstruction(first.model_dir)
    merged_names = set(first.registered)
    result = MergeResult(merged, [first.index], [])
    pending = {r.index: r for r in with_model if r is not first}
    failed: dict[int, str] = {}
    while pending:
        index = max(sorted(pending), key=lambda k: len(merged_names.intersection(pending[k].registered)))
        shared = sorted(merged_names.intersection(pending[index].registered))
        if len(shared) < MIN_SHARED:
            break  # the best-connected band shares too few: so does every other one
        model = pycolmap.Reconstruction(pending[index].model_dir)
        fit = _align(model, merged, shared, seed)
        if fit is None:
            failed[index] = f"its {len(shared)} shared images disagree with the merged bands"
            del pending[index]
            continue
        model.transform(pycolmap.Sim3d(fit[0].matrix()))
        # Shared images keep the pose of the band that brought them first; the bundle adjustment settles them.
        merged_names.update(_add_images(merged, model, merged_names))
        result.merged.append(index)
        result.alignments[index] = fit[1]
        del pending[index]
    for index in sorted(pending):
        shared_count = len(merged_names.intersection(pending[index].registered))
        failed[index] = (f"{shared_count} registered image(s) shared with the merged bands, at least "
                         f"{MIN_SHARED} needed")
    for index in sorted(failed):
        result.unmerged.append(index)
        registered = next(len(r.registered) for r in with_model if r.index == index)
        result.notes.append(f"chunked mapping: band {index} ({registered} registered) not merged: "
                            f"{failed[index]}; widen sfm.chunk_overlap_m")
    return result


def merge_chunks(results: list[ChunkResult], database: Path, image_dir: Path, out_dir: Path,
                 options: SfmOptions, refine_focal: bool, refine_distortion: bool) -> MergeResult:
    """One model from the band models: aligned poses, points triangulated again, one global bundle adjustment.

    Writes the merged model into ``out_dir``. See the module docstring for the order and the rules.
    """
    result = _grow(results, options.seed)
    if result.reconstruction is None:
        return result
    out_dir.mkdir(parents=True, exist_ok=True)
    pipeline = incremental_options(options, refine_focal, refine_distortion)
    # Poses and intrinsics fixed here: the tracks across band borders exist only in the database.
    merged = pycolmap.triangulate_points(result.reconstruction, database, image_dir, out_dir, clear_points=True,
                                         options=pipeline, refine_intrinsics=False)
    adjustment = pipeline.get_global_bundle_adjustment()
    # Robust: with the band poses not quite agreeing, the triangulation joins a few wrong observations
    # across a border (3 px on the simulated section, pulling one camera 3 mm off in a plain least-squares
    # adjustment); a Cauchy loss at 1 px discounts them. The single run's mapper never creates them.
    adjustment.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    adjustment.ceres.loss_function_scale = 1.0
    pycolmap.bundle_adjustment(merged, adjustment)
    pycolmap.ObservationManager(merged).filter_all_points3D(pipeline.mapper.filter_max_reproj_error,
                                                            pipeline.mapper.filter_min_tri_angle)
    merged.write_binary(out_dir)
    result.reconstruction = merged
    problems = validate_model(merged, {})
    if problems:
        result.notes.append(f"chunked mapping: merged model has {len(problems)} problem(s): {'; '.join(problems[:3])}")
    return result
