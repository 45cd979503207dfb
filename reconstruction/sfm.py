"""Sparse reconstruction with pycolmap: SIFT, matching chosen by the data, incremental (or global) mapping.

- One COLMAP camera per physical camera (:class:`CameraPrior`), written to the
  database before extraction, so images of one camera share intrinsics (COLMAP's own
  reader would make one camera per image otherwise).
- Matching: exhaustive for small sets, spatial (from the ENU positions written as
  pose priors) when positions are known, sequential for ordered sequences, and both
  for an ordered sequence with positions: densely sampled video hovers, and the nearest
  neighbours in space are then all copies of one stop, which cut the match graph into
  pieces (seed 003's 1.71 % registration); the sequential pairs, quadratic in the gap,
  keep consecutive stops linked.
- Mapping: incremental by default. Global mapping (GLOMAP) is selectable but, per
  FINDINGS.md (once in six runs it mis-posed an image by 26 deg with a negative focal
  length and a normal-looking mean error), its model is validated and replaced by an
  incremental one when it fails.
- Several models: the largest is kept, the others are handed on (the sfm stage joins
  those it can georegister on their own) and reported; images in none are
  listed as unregistered.
- Chunked mapping of a tall structure (``chunk_height_m``): features and matches stay
  global, the incremental mapping runs per vertical band in parallel and the bands are
  merged (:mod:`reconstruction.chunks`, docs/scale-out.md).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap

from core.errors import UserError
from core.threads import cpu_threads
from reconstruction.chunks import map_chunks, merge_chunks, plan_chunks
from reconstruction.mapping import CameraPrior, SfmOptions, incremental_options, validate_model

log = logging.getLogger("towerscan.sfm")


@dataclass
class SfmResult:
    """What the mapping produced."""

    reconstruction: pycolmap.Reconstruction | None
    registered: list[str]
    unregistered: list[str]
    others: list[pycolmap.Reconstruction]
    """The models that were not kept, largest first (the sfm stage joins those it can georegister)."""
    matching: str
    mapper: str
    timings_s: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def other_models(self) -> list[int]:
        """Registered-image counts of the models that were not kept."""
        return [model.num_reg_images() for model in self.others]


def choose_matching(options: SfmOptions, count: int, have_positions: bool, ordered: bool) -> str:
    """The matcher for ``count`` images: see the module docstring."""
    if options.matching != "auto":
        if options.matching.startswith("spatial") and not have_positions:
            raise UserError(f"sfm.matching: {options.matching} matching needs GPS or flight-log positions")
        return options.matching
    if count <= options.exhaustive_max_images:
        return "exhaustive"
    if have_positions:
        return "spatial+sequential" if ordered else "spatial"
    return "sequential"


def _write_database(database: Path, cameras: dict[str, CameraPrior], image_dir: Path, names: list[str],
                    positions: dict[str, np.ndarray], options: SfmOptions) -> None:
    """Cameras first (one per physical camera), then SIFT per camera group, then position priors."""
    groups: dict[CameraPrior, list[str]] = {}
    for name in names:
        groups.setdefault(cameras[name], []).append(name)
    extraction = pycolmap.FeatureExtractionOptions(max_image_size=options.max_image_size,
                                                   num_threads=options.num_threads)
    extraction.sift.max_num_features = options.max_features
    for prior, group in groups.items():
        with pycolmap.Database.open(database) as db:
            camera_id = db.write_camera(prior.colmap_camera())
        reader = pycolmap.ImageReaderOptions(existing_camera_id=camera_id)
        pycolmap.extract_features(database, image_dir, image_names=group, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction,
                                  device=pycolmap.Device.cpu)
    with pycolmap.Database.open(database) as db:
        existing = {prior.corr_data_id for prior in db.read_all_pose_priors()}
        for image in db.read_all_images():
            if image.name in positions and image.data_id not in existing:
                # Cartesian ENU metres: the spatial matcher then measures neighbours in metres.
                db.write_pose_prior(pycolmap.PosePrior(
                    corr_data_id=image.data_id, position=np.asarray(positions[image.name], dtype=float),
                    coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN))


def _match(database: Path, matching: str, options: SfmOptions) -> None:
    """Run the matcher(s); a second matcher skips the pairs the first already matched (COLMAP's cache)."""
    matcher = pycolmap.FeatureMatchingOptions(num_threads=options.num_threads)
    if matching == "exhaustive":
        pycolmap.match_exhaustive(database, matching_options=matcher, device=pycolmap.Device.cpu)
        return
    if matching.startswith("spatial"):
        pairing = pycolmap.SpatialPairingOptions(ignore_z=False, max_num_neighbors=options.spatial_neighbours,
                                                 max_distance=1e6)
        pycolmap.match_spatial(database, matching_options=matcher, pairing_options=pairing,
                               device=pycolmap.Device.cpu)
    if matching.endswith("sequential"):
        sequential = pycolmap.SequentialPairingOptions(overlap=options.sequential_overlap, quadratic_overlap=True)
        pycolmap.match_sequential(database, matching_options=matcher, pairing_options=sequential,
                                  device=pycolmap.Device.cpu)


def _incremental(database: Path, image_dir: Path, out: Path, options: SfmOptions, refine_focal: bool,
                 refine_distortion: bool) -> dict[int, pycolmap.Reconstruction]:
    pipeline = incremental_options(options, refine_focal, refine_distortion)
    return pycolmap.incremental_mapping(database, image_dir, out, options=pipeline)


def _global(database: Path, image_dir: Path, out: Path, options: SfmOptions, refine_focal: bool,
            refine_distortion: bool) -> dict[int, pycolmap.Reconstruction]:
    pipeline = pycolmap.GlobalPipelineOptions(min_model_size=options.min_model_size, num_threads=options.num_threads,
                                              random_seed=options.seed)
    pipeline.mapper.bundle_adjustment.refine_focal_length = refine_focal
    pipeline.mapper.bundle_adjustment.refine_extra_params = refine_distortion
    pipeline.mapper.global_positioning.use_gpu = False
    pipeline.mapper.bundle_adjustment.ceres.use_gpu = False
    return pycolmap.global_mapping(database, image_dir, out, options=pipeline)


def _plan_chunks(names: list[str], positions: dict[str, np.ndarray], options: SfmOptions) -> list[list[str]]:
    """The vertical bands to map (one: map at once); checked before any feature is extracted."""
    if options.chunk_height_m is None:
        return [names]
    missing = [n for n in names if n not in positions]
    if missing:
        raise UserError(f"sfm.chunk_height_m: chunked mapping places images by the height of their GPS or "
                        f"flight-log positions, and {len(missing)} of {len(names)} image(s) have none "
                        f"(e.g. {missing[0]})")
    if options.mapper == "global":
        raise UserError("sfm.chunk_height_m: chunked mapping maps the bands incrementally; set sfm.mapper: "
                        "incremental or leave chunk_height_m unset")
    return plan_chunks({n: float(positions[n][2]) for n in names}, options.chunk_height_m, options.chunk_overlap_m)


def _chunked(database: Path, image_dir: Path, mapper_dir: Path, chunks: list[list[str]], options: SfmOptions,
             refine: tuple[bool, bool], timings: dict[str, float],
             notes: list[str]) -> dict[int, pycolmap.Reconstruction]:
    """Map the bands in parallel and merge them; the merged model and the unmerged bands' models, largest first."""
    begin = time.perf_counter()
    results = map_chunks(database, image_dir, chunks, mapper_dir, options, *refine)
    timings["map"] = time.perf_counter() - begin
    begin = time.perf_counter()
    merge = merge_chunks(results, database, image_dir, mapper_dir / "merged", options, *refine)
    timings["merge"] = time.perf_counter() - begin
    sizes = ", ".join(f"{len(r.registered)}/{len(r.names)}" for r in results)
    worst = max((a["rms_relative"] for a in merge.alignments.values()), default=0.0)
    notes.append(f"chunked mapping: {len(chunks)} bands of up to {options.chunk_height_m} m sharing "
                 f"{options.chunk_overlap_m} m (registered/images per band: {sizes}); merged "
                 f"{len(merge.merged)} of {len(chunks)}, worst alignment rms {100 * worst:.3f} % of the shared "
                 f"cameras' spread; map {timings['map']:.1f} s with {options.chunk_workers} worker(s), "
                 f"merge {timings['merge']:.1f} s")
    notes.extend(merge.notes)
    for note in notes:
        log.debug(note)  # the caller reports the notes (the sfm stage as warnings)
    models: dict[int, pycolmap.Reconstruction] = {0: merge.reconstruction} if merge.reconstruction else {}
    # Bands that could not be merged are reported as other models, as a single run's extra models are.
    for result in results:
        if result.index in merge.unmerged and result.model_dir is not None:
            models[len(models)] = pycolmap.Reconstruction(result.model_dir)
    return models


def run_sfm(image_dir: Path, names: list[str], cameras: dict[str, CameraPrior], work_dir: Path,
            positions: dict[str, np.ndarray] | None = None, options: SfmOptions | None = None,
            ordered: bool = False) -> SfmResult:
    """SIFT, matching and mapping of ``names`` (relative to ``image_dir``) into ``work_dir``.

    ``ordered``: ``names`` are a sequence in capture order (video frames).
    ``work_dir`` receives ``database.db`` and the models COLMAP writes (``mapper/<k>/``);
    the caller writes the kept model. ``positions``: image name -> ENU metres.
    """
    options = options or SfmOptions()
    options = options.model_copy(update={"num_threads": cpu_threads(options.num_threads)})  # the batch's share
    positions = positions or {}
    if len(names) < 3:
        raise UserError(f"{image_dir}: {len(names)} usable image(s); SfM needs at least 3")
    chunks = _plan_chunks(names, positions, options)
    pycolmap.set_random_seed(options.seed)
    work_dir.mkdir(parents=True, exist_ok=True)
    database = work_dir / "database.db"
    database.unlink(missing_ok=True)
    timings: dict[str, float] = {}
    begin = time.perf_counter()
    _write_database(database, cameras, image_dir, names, positions, options)
    timings["extract"] = time.perf_counter() - begin
    matching = choose_matching(options, len(names), sum(n in positions for n in names) >= 3, ordered)
    begin = time.perf_counter()
    _match(database, matching, options)
    timings["match"] = time.perf_counter() - begin
    refine = (not all(cameras[n].calibrated for n in names),
              options.refine_distortion if options.refine_distortion is not None
              else not all(cameras[n].calibrated for n in names))
    mapper_dir = work_dir / "mapper"
    mapper_dir.mkdir(exist_ok=True)
    notes: list[str] = []
    begin = time.perf_counter()
    mapper = options.mapper
    if len(chunks) > 1:
        models = _chunked(database, image_dir, mapper_dir, chunks, options, refine, timings, notes)
    else:
        models = (_global if mapper == "global" else _incremental)(database, image_dir, mapper_dir, options, *refine)
    if mapper == "global":
        best = max(models.values(), key=lambda r: r.num_reg_images(), default=None)
        problems = validate_model(best, cameras) if best is not None else ["no model"]
        if problems:
            notes.append(f"global mapping rejected ({'; '.join(problems[:3])}); incremental mapping used")
            log.warning(notes[-1])
            mapper = "incremental"
            models = _incremental(database, image_dir, mapper_dir, options, *refine)
    timings.setdefault("map", time.perf_counter() - begin)
    ordered = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)
    kept = ordered[0] if ordered else None
    registered = sorted(img.name for img in kept.images.values() if img.has_pose) if kept else []
    unregistered = sorted(set(names) - set(registered))
    return SfmResult(kept, registered, unregistered, ordered[1:], matching, mapper, timings, notes)
