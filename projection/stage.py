"""The ``projection`` stage and ``towerscan project``: cracks on the mesh, once, measured in 3D.

Reads the georegistered cameras (``sfm/model``), the surface mesh (``mesh/``) and the
per-image crack features (``segmentation/``); writes ``projection/cracks.json``
(``towerscan.cracks/1``; ids by place, kept from the cracks.json it replaces and a previous inspection's:
:mod:`projection.ids`) and ``projection/stats.json``. Tolerances are in GSD, taken
from the projection itself (median hit distance / focal length), so one set of options
serves any camera and standoff.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
import trimesh
from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from core.atomic import write_json_atomic
from core.documents import read_document
from core.errors import UserError
from core.partial import PartialStore, file_digest
from core.workspace import CRACKS_JSON, STATS_JSON
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from projection.design import along_box_edge, oblique
from projection.ids import PREVIOUS_INSPECTION, RERUN, EarlierCracks, assign_ids
from projection.joints import ImageLines, JointFilter, ends_in_view, is_joint
from projection.linking import (
    Linker,
    LinkMode,
    LinkSettings,
    covisible_earlier,
    flight_order,
    footprint_counts,
    matched_images,
    shared_point_counts,
)
from projection.matching import SurfMatcher
from projection.measure import crack_record, resolution_floor_px
from projection.merge import CollinearRule, MergedCrack, join_collinear, merge_pieces
from projection.pieces import FOUND_MIN_POINTS, ProjectionResume, finders, project_incrementally
from projection.raycast import MeshCaster, PosedCamera

log = logging.getLogger(__name__)

CRACKS_SCHEMA = "towerscan.cracks/1"
STATS_SCHEMA = "towerscan.projection-stats/1"


class ProjectionOptions(BaseModel):
    """Options of the projection stage (``stages.projection`` in the job YAML)."""

    model_config = ConfigDict(extra="forbid")

    incremental: LinkMode = "mesh"
    """Seed 002's incremental projection: each image's crack pixels that its covisible earlier images already
    placed are linked to those points and not cast (projection.linking): ``surf`` finds them through SURF matches
    and a USAC homography (the mesh's exact overlap where it does not hold), ``mesh`` through the exact overlap
    alone, ``off`` casts every pixel. Whatever is cast is de-duplicated in 3 D against every point placed so far,
    and the merge consolidates. ``mesh`` by default: on the test suite's simulated tower (36 views at scale 0.2)
    both linked the same share of the crack pixels (rays cast 0.31 and 0.44 of casting all), but SURF, our own
    in numpy, costs some 20-40 ms an image and a few ms a pair, where Embree casts a ray in about 2 us: surf
    took 4-8 times as long as ``off``, mesh 1.0-1.5 times (tests/benchmarks/bench_projection.py)."""
    overlap_neighbours: int = Field(6, ge=1)
    """Earlier images each image is matched with: those sharing the most SfM points with it (a column's
    neighbours above and below, and the columns beside it, not only the image before)."""
    min_shared_points: int = Field(15, ge=1)
    """Fewer shared SfM points than this and two images are not matched."""
    surf_max_side_px: int = Field(256, ge=0)
    """SURF runs on each image reduced by JPEG's own 1/2, 1/4 or 1/8 decoding until its long side is at most
    this (0: full size). The homography only proposes links, each confirmed by the camera model to the
    duplicate tolerance, so its accuracy need not be a full-size pixel's: on the test suite's simulated tower,
    150 keypoints at 256 px linked as many pixels as 200 at 320 px and 400 at 500 px within 3 %, in a third of
    the time of the latter."""
    duplicate_tolerance_gsd: float = Field(3.0, gt=0)
    """A point this close to one already placed is the same point seen again."""
    link_gsd: float = Field(6.0, gt=0)
    """Pieces and skeleton nodes this close belong to one crack (more than the duplicate tolerance, so
    what an image adds beyond an earlier image's points joins them)."""
    gap_gsd: float = Field(100.0, ge=0)
    """Pieces whose ends face each other across a gap this short are one crack broken by the segmentation.
    A crack crossing a joint is cut over the joint's band: 37 mm (39 GSD) for the wide-crack scene's W3
    across the 6 mm joint, counted twice at 30. A crack thinner than a pixel is found in stretches: with
    the weights shipped on 2026-12-14 (afternoon) the half-size pier's P2 (0.35 mm at 1.0 mm GSD) came in
    four pieces 25-80 mm apart and P1 in three: 5 duplicates at 40, 2 at 60, none at 80; the full-size pier
    3, 2 and 1. The demo, the wide-crack scene and the unseen tower, at half and full size, kept their
    counts. 100 since the gated flip average (2026-12-14, evening): the full-size pier's P1, tapering to
    0.26 mm (half a pixel at 0.55 mm GSD), was lost over 47 mm (85 GSD) near its top, and the demo's B
    (0.5 mm at 0.96 mm GSD) joins across its gap too; every other scene kept its counts."""
    collinear_gap_ratio: float = Field(0.5, ge=0)
    """Cracks in line are one crack across a gap up to this fraction of the shorter one's length
    (merge.join_collinear; 0 turns it off): a crack that thins below resolution over a stretch. The
    full-size pier's P1 came in three pieces 660, 707 and 112 mm long, 133 and 45 mm apart."""
    collinear_max_gap_gsd: float = Field(300.0, ge=0)
    """... and up to this long."""
    collinear_angle_deg: float = Field(15.0, gt=0, lt=90)
    """... with each end in the other's forward cone of this half-angle."""
    spacing_gsd: float = Field(1.5, gt=0)
    """Grid on which the merged crack points are thinned before the skeleton graph."""
    min_branch_mm: float = Field(20.0, ge=0)
    """Shorter side paths of the skeleton are spurs, not branches."""
    min_length_mm: float = Field(10.0, ge=0)
    """Cracks shorter than this after the merge are dropped as speckle."""
    min_length_to_width: float = Field(15.0, ge=0)
    """Cracks shorter than this many times their median width are pores or spalling, not cracks (the
    demo's one false crack was a 20 mm long pore 3.1 mm wide, 6.5; the unseen tower's at full size a
    21 mm chain of pores, 10.2). Over the seven evaluated runs every true crack above 15 measured 23 or
    more; below it lay only single-image crumbs, 13-21 mm, of the pier's cracks thinner than a pixel."""
    unconfirmed_width_gsd: float = Field(3.0, ge=0)
    """A crack at least this many GSD wide (median) is resolved in every image that sees it: when no more
    than ``unconfirmed_share`` of the images that see it found it (its ``confidence``), the views do not
    confirm it and it is dropped (0 turns the test off). Cracks thinner than a pixel are found in
    stretches, image by image, so a low share alone says nothing; wide and unconfirmed were grain blobs
    beside a crack thinner than a pixel, stain rims, and a stretch of formwork line one view of thirteen
    marked. Over 38 projections of the simulated scenes (146 crack records, 16 false; segmentations of
    six weights and refinements) this dropped 8 false cracks and no true one: the widest true crack found
    in at most a third of its views measured 2.0 GSD. At a share of one half a true 969 mm crack 3.25 GSD
    wide, found in half its views, would go."""
    unconfirmed_share: float = Field(1.0 / 3.0, ge=0, le=1)
    """... see ``unconfirmed_width_gsd``."""
    id_tolerance_mm: float = Field(20.0, gt=0)
    """A crack keeps the id of an earlier crack (the ``cracks.json`` it replaces, a previous inspection's) that it
    overlaps: a point of one this close to the other overlaps it (projection.ids). Placement repeats to about
    2 mm between runs on the same images and to a few mm across inspections; the next crack is 30 mm away and
    more on the random scenes."""
    id_min_overlap: float = Field(0.5, gt=0, le=1)
    """... and at least this share of each one's length overlaps the other: a crack that grew to more than
    twice its length, or a short one lying along a long one, is another crack."""
    joint_min_length_gsd: float = Field(100.0, gt=0)
    """A straight level or plumb line at least this long ..."""
    joint_max_rms_gsd: float = Field(1.0, ge=0)
    """... and no more crooked than this (RMS off its line) is a joint or formwork line, not a crack."""
    joint_filter: bool = True
    joint_probe_gsd: float = Field(20.0, ge=0)
    """A straight level line is a joint only when it runs through: no camera sees the surface this far,
    or twice this far, beyond either of its ends (projection.joints.ends_in_view; the probe must lie
    within a quarter of this of the mesh). Each image's segments are tested against its own view, what
    they make merged against every view. 20 GSD: beyond the blur and the skeleton's ragged end, short
    of the next crack (random scenes keep cracks 30 mm apart and more). 0 takes every straight level
    line for a joint, as before 2026-12-20: random scenes' level cracks beside joints were erased."""
    joint_frame_margin_px: float = Field(20.0, ge=0)
    """... and a probe counts as seen only this far inside a frame: the segmentation's ``border_px``, within
    which it draws no crack (a joint it did not take for a line ended there, 20 px in, in every view)."""
    edge_band_gsd: float = Field(30.0, ge=0)
    """On a box: cracks lying mostly this close to a vertical edge, along it, are the silhouette or the
    chamfer's shadow (projection.design); 0 turns the test off."""
    edge_band_min_mm: float = Field(25.0, ge=0)
    """... and at least this close, whatever the GSD: the Poisson mesh rounds an edge and runs on past it
    by about 2 cm, and the silhouette lands there (the full-size pier's stubs: 14 and 19 mm off the edge)."""
    grazing_limit_deg: float = Field(40.0, gt=0, le=90)
    """Hits more oblique than this are not used to place a crack: across the view the surface is
    resolved cos(angle) as finely (0.77 at 40 degrees). A pier's corner columns see both faces at 45
    to 75 degrees, for the SfM's sake; cracks placed from there were artefacts (30-80 mm wide from 60
    degrees; 18 false ones on the half-size pier from the 45-degree column, which 55 let through: precision
    0.18, 1.0 at 40). The tower's views reach about 52 degrees at their sides: at 40, not 55, the demo
    placed its cracks 1.58 mm from the truth instead of 1.89 and the wide-crack scene measured widths
    within 5.7 % instead of 9.1 %, no crack lost. Checked on the mesh and, where the job names a
    structure, on its design surface (the mesh rounds corners off)."""


def read_model(model_dir: Path) -> pycolmap.Reconstruction:
    """A COLMAP model (binary or text); an unreadable one is a :class:`UserError`."""
    try:
        return pycolmap.Reconstruction(str(model_dir))
    except Exception as err:  # pycolmap raises plain RuntimeError / ValueError on a bad folder
        raise UserError(f"{model_dir}: cannot read the COLMAP model: {err}") from err


def views_of(reconstruction: pycolmap.Reconstruction) -> dict[str, PosedCamera]:
    """Posed cameras of a model, by image name."""
    return {image.name: PosedCamera(reconstruction.cameras[image.camera_id], image.cam_from_world().matrix())
            for image in reconstruction.images.values() if image.has_pose}


def load_views(model_dir: Path) -> dict[str, PosedCamera]:
    """Posed cameras of a COLMAP model (binary or text), by image name."""
    return views_of(read_model(model_dir))


def shared_points(reconstruction: pycolmap.Reconstruction) -> dict[tuple[str, str], int]:
    """How many 3-D points each pair of posed images of a model shares (empty for a model without points)."""
    names = {image_id: image.name for image_id, image in reconstruction.images.items() if image.has_pose}
    point_ids, image_ids = [], []
    for point_id, point in reconstruction.points3D.items():
        for element in point.track.elements:
            point_ids.append(point_id)
            image_ids.append(element.image_id)
    counts = shared_point_counts(np.asarray(point_ids, np.int64), np.asarray(image_ids, np.int64))
    return {(names[a], names[b]): n for (a, b), n in counts.items() if a in names and b in names}


def _with_cracks(counts: dict[tuple[str, str], int], with_cracks: set[str]) -> dict[tuple[str, str], int]:
    """The pairs of images that both have crack pixels: only those can link anything."""
    return {pair: n for pair, n in counts.items() if pair[0] in with_cracks and pair[1] in with_cracks}


def _start_matching(reconstruction: pycolmap.Reconstruction, views: dict[str, PosedCamera], order: list[str],
                    with_cracks: set[str], options: ProjectionOptions, image_dir: Path | None
                    ) -> tuple[LinkSettings, dict[tuple[str, str], int], dict[str, list[str]], SurfMatcher | None]:
    """The link settings, the pairs' shared SfM points, each image's covisible earlier images (among the images
    ``with_cracks``) and (``surf``) the SURF matcher, already matching the first images while the mesh loads."""
    settings = LinkSettings(options.incremental, options.duplicate_tolerance_gsd, options.overlap_neighbours,
                            options.min_shared_points, options.surf_max_side_px)
    if options.incremental == "off":
        return settings, {}, {}, None
    if options.incremental == "surf" and image_dir is None:
        log.warning("projection: no image folder given; surf matching falls back to the mesh's overlap")
    counts = shared_points(reconstruction)
    earlier = covisible_earlier(order, _with_cracks(counts, with_cracks), settings)
    return settings, counts, earlier, _surf_matcher(settings, views, order, earlier, image_dir) if counts else None


def _surf_matcher(settings: LinkSettings, views: dict[str, PosedCamera], order: list[str],
                  earlier: dict[str, list[str]], image_dir: Path | None) -> SurfMatcher | None:
    """The SURF matcher of the images that take part in a pair (``surf`` with an image folder; else None)."""
    if settings.mode != "surf" or image_dir is None:
        return None
    return SurfMatcher({name: image_dir / name for name in matched_images(earlier)},
                       {name: view.size for name, view in views.items()}, order, earlier,
                       settings.surf_max_side_px, settings.surf)


def _linker(settings: LinkSettings, counts: dict[tuple[str, str], int], earlier: dict[str, list[str]],
            matcher: SurfMatcher | None, with_cracks: set[str], views: dict[str, PosedCamera], caster: MeshCaster,
            order: list[str], image_dir: Path | None, too_oblique: Callable | None) -> tuple[Linker, dict[str, Any]]:
    """The incremental projection's linker, and what ``stats.json`` says of its covisibility: the SfM points' or,
    for a model of cameras only (a rig's, the simulator's true cameras), the cameras' footprints on the mesh."""
    if settings.mode == "off":
        return Linker(settings, order, {}, caster), {"covisibility": "none", "covisibility_rays": 0}
    source, rays = "sfm points", 0
    if not counts:
        (counts, rays), source = footprint_counts({name: views[name] for name in with_cracks}, caster), "footprints"
        settings = replace(settings, min_shared_points=1)
        earlier = covisible_earlier(order, counts, settings)
        matcher = _surf_matcher(settings, views, order, earlier, image_dir)
    return (Linker(settings, order, earlier, caster, matcher, too_oblique),
            {"covisibility": source, "covisibility_rays": rays})


def load_mesh(path: Path, grazing_limit_deg: float = 75.0) -> MeshCaster:
    """A ray caster over the mesh file (PLY, OBJ, GLB...); an empty or unreadable mesh is a :class:`UserError`.

    Hits more oblique than ``grazing_limit_deg`` are flagged ``grazing`` (not ``ok``)."""
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as err:
        raise UserError(f"{path}: cannot read the mesh: {err}") from err
    if len(mesh.faces) == 0:
        raise UserError(f"{path}: the mesh has no triangles")
    return MeshCaster(mesh.vertices, mesh.faces, grazing_limit_deg)


def load_features(features_dir: Path) -> dict[str, dict]:
    """Per-image ``<stem>.features.json`` documents keyed by image name; unreadable ones are skipped (logged)."""
    documents = {}
    for path in sorted(features_dir.glob("*.features.json")):
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
            documents[document["image"]] = document
        except (OSError, ValueError, KeyError) as err:
            log.warning("%s: skipped, unreadable crack features (%s)", path, err)
    return documents


def _gsd_mm(views: dict[str, PosedCamera], caster: MeshCaster) -> float:
    """Median GSD of the views: the distance to the surface at the image centre over the focal length."""
    values = []
    for view in views.values():
        width, height = view.size
        hit = caster.cast_pixels(view, np.array([[width / 2.0, height / 2.0]]))
        if hit.ok[0]:
            values.append(hit.distances[0] / float(view.camera.mean_focal_length()) * 1000.0)
    if not values:
        raise UserError("projection: no camera sees the mesh: check that the mesh and the cameras share a frame")
    return float(np.median(values))


def _seen_in(views: dict[str, PosedCamera], caster: MeshCaster, polylines: list[np.ndarray],
             gsd_m: float) -> list[str]:
    """Images whose frame holds, visible on the mesh, half the crack (main polyline and branches together)
    or ``FOUND_MIN_POINTS`` GSD of it.

    The same stretch of the same lines as an image must find to count as having found the crack
    (``finders``), so that ``confidence`` compares like with like: a long crack crossing many frames
    counts each of them, and a branch found by an image that misses the main line is seen by it too.
    """
    steps = [np.linalg.norm(np.diff(points, axis=0), axis=1) for points in polylines]
    enough = min(0.5 * float(sum(s.sum() for s in steps)), FOUND_MIN_POINTS * gsd_m)
    seen = []
    for name, view in views.items():
        visible_m = 0.0
        for points, step in zip(polylines, steps, strict=True):
            _, inside = view.in_frame(points)
            visible = inside.copy()
            visible[inside] = caster.visible_from(view, points[inside]) if inside.any() else []
            visible_m += float(step[visible[:-1] & visible[1:]].sum())
        if visible_m >= enough > 0:
            seen.append(name)
    return seen


def _branches_off_joints(lines: list[MergedCrack], collinear: CollinearRule | None) -> list[MergedCrack]:
    """The cracks that hang off joint lines, each on its own, joined where they are in line across the joint.

    A crack crossing a joint merges with it, the joint as the main line and the crack's two halves as
    branches. Kept whole, that was a crack as long as the joint (2.5 m on a random pier, its crossing
    crack lost in it); dropped whole, the crack went with the joint.
    """
    freed = [MergedCrack(main=points, main_widths_mm=widths, images=line.images, pieces=line.pieces)
             for line in lines for points, widths in line.branches]
    return join_collinear(freed, collinear) if freed and collinear is not None else freed


def _edge_band_m(options: ProjectionOptions, gsd_m: float) -> float:
    """How near a box's vertical edge the mesh is the edge's (``edge_band_gsd``, ``edge_band_min_mm``)."""
    return max(options.edge_band_gsd * gsd_m, options.edge_band_min_mm / 1000.0) if options.edge_band_gsd else 0.0


def _merge(pieces: list, structure: CylinderSpec | FrustumSpec | BoxSpec | None, reject: Callable | None,
           options: ProjectionOptions, gsd_m: float) -> tuple[list, list, dict[str, list]]:
    """Merge the placed pieces across images; (merged, kept longest first, the dropped by reason)."""
    collinear = CollinearRule(options.collinear_gap_ratio, options.collinear_max_gap_gsd * gsd_m,
                              options.collinear_angle_deg, options.link_gsd * gsd_m, options.gap_gsd * gsd_m)
    collinear = collinear if options.collinear_gap_ratio > 0 else None
    merged = merge_pieces(pieces, options.spacing_gsd * gsd_m, options.link_gsd * gsd_m,
                          options.min_branch_mm / 1e3, options.gap_gsd * gsd_m, collinear)
    # Joints assembled from short pieces only show as a line after the merge: test again.
    lines = [m for m in merged if reject is not None and reject(m.main)]
    joint_ids = {id(m) for m in lines}  # by identity: the cracks' arrays make == ambiguous
    merged = [m for m in merged if id(m) not in joint_ids] + _branches_off_joints(lines, collinear)
    edges = [m for m in merged if along_box_edge(structure, m.main, _edge_band_m(options, gsd_m))]
    rejected = joint_ids | {id(m) for m in edges}
    short = [m for m in merged if m.length_m * 1000.0 < options.min_length_mm]
    rejected |= {id(m) for m in short}
    kept = sorted((m for m in merged if id(m) not in rejected), key=lambda m: -m.length_m)
    return merged, kept, {"lines": lines, "edges": edges, "short": short}


def width_methods(features: dict[str, dict]) -> set[str]:
    """The width methods the features' pairs came from (``edge``, ``integral``; ``edge`` where unnamed)."""
    return {pair.get("method", "edge") for document in features.values()
            for segment in document.get("segments", []) for pair in segment.get("pairs", [])}


def _measure(kept: list, sightings: Any, views: dict[str, PosedCamera], caster: MeshCaster,
             structure: CylinderSpec | FrustumSpec | BoxSpec | None, gsd_mm: float,
             options: ProjectionOptions, floor_mm: float) -> tuple[list[dict], list[dict], list[dict]]:
    """The kept cracks measured, with the images that found and see them; (measured, not stubby, confirmed)."""
    gsd_m = gsd_mm / 1000.0
    lines_of = [[m.main, *(b for b, _ in m.branches)] for m in kept]
    found_by = finders([np.concatenate(lines) for lines in lines_of], sightings,
                       options.duplicate_tolerance_gsd * gsd_m)
    measured = [crack_record("", replace(crack, images=sorted({*crack.images, *found})), structure, gsd_mm,
                             _seen_in(views, caster, lines, gsd_m), floor_mm)
                for crack, found, lines in zip(kept, found_by, lines_of, strict=True)]
    records = [record for record in measured
               if record["length_mm"] >= options.min_length_to_width * record["median_width_mm"]]
    confirmed = [record for record in records if not _unconfirmed(record, gsd_mm, options)]
    return measured, records, confirmed


def _resume(partial_dir: Path, model_dir: Path, mesh_path: Path, features_dir: Path,
            structure: CylinderSpec | FrustumSpec | BoxSpec | None, options: ProjectionOptions) -> ProjectionResume:
    """The images an interrupted run projected, in a store of every input any image's projection depends on
    (:class:`~projection.pieces.ProjectionResume`): the options, structure, cameras, mesh and all features."""
    inputs = [path for path in sorted(model_dir.iterdir()) if path.is_file()]
    inputs += [mesh_path, *sorted(features_dir.glob("*.features.json"))]
    return ProjectionResume(PartialStore.open(partial_dir, options.model_dump(mode="json"),
                                              structure.model_dump(mode="json") if structure else None,
                                              [(path.name, file_digest(path)) for path in inputs]))


def project_cracks(model_dir: Path, mesh_path: Path, features_dir: Path, out_dir: Path,
                   structure: CylinderSpec | FrustumSpec | BoxSpec | None = None,
                   options: ProjectionOptions | None = None, origin: dict | None = None,
                   partial_dir: Path | None = None, previous_path: Path | None = None,
                   previous_inspection_path: Path | None = None, image_dir: Path | None = None,
                   capture_times: dict[str, str] | None = None) -> list[Path]:
    """Project, merge and measure; write ``cracks.json`` and ``stats.json`` into ``out_dir``.

    ``partial_dir``: the partial area (:mod:`core.partial`) each image's projection is saved to, a batch at a
    time, and a rerun after a kill replays them from (``stats.json`` ``reused_items``); the caller removes it
    once the outputs are in place. ``previous_path``: the ``cracks.json`` this run replaces (absent or unreadable:
    none), ``previous_inspection_path``: a previous inspection's; cracks found again keep their ids
    (:mod:`projection.ids`). ``image_dir``: the images (by name) the ``surf`` mode matches; ``capture_times``
    (ISO 8601 by name) set the flight order with the names."""
    options = options or ProjectionOptions()
    begin = time.perf_counter()
    reconstruction = read_model(model_dir)
    views = views_of(reconstruction)
    features = load_features(features_dir)
    order = flight_order([name for name in features if name in views], capture_times)
    with_cracks = {name for name in order
                   if any(len(segment["skeleton_px"]) for segment in features[name].get("segments", []))}
    matching = _start_matching(reconstruction, views, order, with_cracks, options, image_dir)
    caster = load_mesh(mesh_path, options.grazing_limit_deg)
    resume = None if partial_dir is None else _resume(partial_dir, model_dir, mesh_path, features_dir, structure,
                                                      options)
    missing = sorted(name for name in views if name not in features)
    if missing:
        log.warning("%d registered image(s) have no crack features: %s", len(missing), ", ".join(missing[:5]))
    gsd_mm = _gsd_mm(views, caster)
    gsd_m = gsd_mm / 1000.0
    timings: dict[str, float] = {}
    limits = JointFilter(options.joint_min_length_gsd * gsd_m, options.joint_max_rms_gsd * gsd_m,
                         probe_m=options.joint_probe_gsd * gsd_m,
                         surface_tolerance_m=options.joint_probe_gsd * gsd_m / 4.0,
                         frame_margin_px=options.joint_frame_margin_px, edge_band_m=_edge_band_m(options, gsd_m))
    lines = {name: ImageLines.from_features(document) for name, document in features.items()}
    name_of = {id(view): name for name, view in views.items()}

    def joint_in_view(points: np.ndarray, view: PosedCamera) -> bool:
        return is_joint(points, structure, limits) and not ends_in_view(
            points, {name_of[id(view)]: view}, caster, limits, structure, lines)

    def joint(points: np.ndarray) -> bool:
        return is_joint(points, structure, limits) and not ends_in_view(points, views, caster, limits, structure, lines)

    too_oblique = ((lambda points, view: oblique(structure, points, view.centre, options.grazing_limit_deg))
                   if structure is not None else None)
    linker, covisibility = _linker(*matching, with_cracks, views, caster, order, image_dir, too_oblique)
    with tqdm(total=len(features), desc="project", unit="img", disable=None) as bar:
        try:
            pieces, counts, sightings = project_incrementally(
                views, features, caster, options.duplicate_tolerance_gsd * gsd_m, linker,
                progress=lambda _: bar.update(), reject=joint_in_view if options.joint_filter else None,
                oblique=too_oblique, resume=resume)
        finally:
            linker.close()
    released, joint_lines = (_release_unconfirmed_joints(pieces, sightings, joint, options, gsd_m)
                             if options.joint_filter else (0, []))
    timings["project"] = time.perf_counter() - begin
    merge_begin = time.perf_counter()
    cracks_only = [piece for piece in pieces if not piece.joint]
    merged, kept, dropped = _merge(cracks_only, structure, joint if options.joint_filter else None, options,
                                   gsd_m)
    timings["merge"] = time.perf_counter() - merge_begin
    floor_mm = resolution_floor_px(width_methods(features)) * gsd_mm
    measured, records, confirmed = _measure(kept, sightings, views, caster, structure, gsd_mm, options, floor_mm)
    rejected = _rejections(joint_lines, dropped, measured, records, confirmed)
    retired_ids = assign_ids(confirmed, _earlier_cracks(previous_path, previous_inspection_path),
                             options.id_tolerance_mm, options.id_min_overlap)
    timings["total"] = time.perf_counter() - begin
    document: dict[str, Any] = {"schema": CRACKS_SCHEMA, "frame": "ENU", "gsd_mm": round(gsd_mm, 5),
                                "width_floor_mm": round(floor_mm, 5), "cracks": confirmed,
                                "retired_ids": retired_ids}
    if origin:
        document["origin"] = {key: origin[key] for key in ("lat", "lon", "alt_m")}
    stats = {"schema": STATS_SCHEMA, "images": counts["images"], "images_without_features": missing,
             "mode": options.incremental, "rays_cast": counts["rays"] + covisibility["covisibility_rays"],
             "rays_full": counts["rays_full"], "overlap_pairs": counts["overlap_pairs"],
             "homography_pairs": counts["homography_pairs"], "mesh_pairs": counts["mesh_pairs"],
             "matched_segments": counts["matched_segments"], "linked_segments": counts["linked_segments"],
             "linked_points": counts["linked_points"], "covisibility": covisibility["covisibility"],
             "hits": counts["hits"], "duplicates_skipped": counts["duplicates"],
             "joint_segments_rejected": counts["rejected"] - released,
             "joint_segments_released": released, "joint_lines_rejected": len(dropped["lines"]),
             "pieces": len(cracks_only), "merged": len(cracks_only) - len(merged),
             "collinear_bridges": sum(len(m.bridges) for m in merged),
             "edge_lines_rejected": len(dropped["edges"]),
             "dropped_short": len(dropped["short"]),
             "dropped_stubby": len(measured) - len(records),
             "dropped_unconfirmed": len(records) - len(confirmed),
             "cracks": len(confirmed), "gsd_mm": gsd_mm, "rejected_candidates": rejected,
             "reused_items": resume.reused if resume is not None else 0,
             "timings_s": {k: round(v, 3) for k, v in timings.items()}}
    out_dir = Path(out_dir)
    return [write_json_atomic(out_dir / CRACKS_JSON, document), write_json_atomic(out_dir / STATS_JSON, stats)]


def _earlier_cracks(previous_path: Path | None, previous_inspection_path: Path | None) -> list[EarlierCracks]:
    """The earlier documents whose ids the cracks keep: the replaced ``cracks.json``, then a previous inspection's.

    The replaced file is the workspace's own output: one that cannot be read is skipped with a warning (the
    ids start afresh); a previous inspection the job names must be readable (:class:`UserError`)."""
    earlier = []
    if previous_path is not None and Path(previous_path).is_file():
        try:
            earlier.append(_matchable_cracks(RERUN, previous_path))
        except UserError as err:
            log.warning("%s: its crack ids are not kept (%s)", previous_path, err)
    if previous_inspection_path is not None:
        earlier.append(_matchable_cracks(PREVIOUS_INSPECTION, Path(previous_inspection_path)))
    return earlier


def _matchable_cracks(source: str, path: Path) -> EarlierCracks:
    """The cracks and retired ids of a ``cracks.json``, each crack checked to have what matching reads (a
    :class:`UserError` if not)."""
    document = read_document(path, CRACKS_SCHEMA, "cracks")
    cracks, retired = document.get("cracks"), document.get("retired_ids", [])
    if not isinstance(cracks, list) or not isinstance(retired, list):
        raise UserError(f"{path}: 'cracks' and 'retired_ids' must be lists")
    for number, crack in enumerate(cracks, start=1):
        if not isinstance(crack, dict) or "id" not in crack or "length_mm" not in crack \
                or len(crack.get("polyline_m", [])) < 2:
            raise UserError(f"{path}: crack {number}: needs an id, length_mm and a polyline_m of 2 points or more")
    return EarlierCracks(source, cracks, tuple(str(crack_id) for crack_id in retired))


def _release_unconfirmed_joints(pieces: list, sightings: dict[str, np.ndarray], joint: Callable,
                                options: ProjectionOptions, gsd_m: float) -> tuple[int, list]:
    """Segments each image took for a joint go back to the cracks when, merged across images, they are no
    joint (``joint``: not straight and level, or a camera sees where the line ends); how many went back.

    One image sees a long level crack cross its whole frame like a joint; the image after it sees where
    it ends. The segments were placed all the same (so later images' points of the line were counted as
    repeats): released, they carry the crack's points, and their images count as having found it.
    Also returns the merged lines that stay joints (the rejected candidates' "joint segments")."""
    joint_pieces = [piece for piece in pieces if piece.joint]
    if not joint_pieces:
        return 0, []
    lines = merge_pieces(joint_pieces, options.spacing_gsd * gsd_m, options.link_gsd * gsd_m,
                         options.min_branch_mm / 1e3, options.gap_gsd * gsd_m, None)
    confirmed = [joint(line.main) for line in lines]
    released = {key for line, kept in zip(lines, confirmed, strict=True) if not kept for key in line.pieces}
    for piece in joint_pieces:
        if (piece.image, piece.segment) in released:
            piece.joint = False
            sightings[piece.image] = np.concatenate([sightings[piece.image], piece.points])
    return (sum(1 for piece in joint_pieces if not piece.joint),
            [line for line, kept in zip(lines, confirmed, strict=True) if kept])


def _rejections(joint_lines: list, dropped: dict[str, list], measured: list[dict], records: list[dict],
                confirmed: list[dict]) -> list[dict[str, Any]]:
    """Every candidate a filter removed, by reason: the image joint filter's pieces (merged into lines), the
    merged lines the joint, box-edge and length filters dropped, and the measured cracks the width and
    confirmation tests dropped."""
    kept_records, kept_confirmed = {id(r) for r in records}, {id(r) for r in confirmed}
    return _rejected_candidates({
        "joint segments": [m.main for m in joint_lines],
        "joint line": [m.main for m in dropped["lines"]],
        "along a box edge": [m.main for m in dropped["edges"]],
        "shorter than min_length_mm": [m.main for m in dropped["short"]],
        "length under min_length_to_width widths": [r["polyline_m"] for r in measured if id(r) not in kept_records],
        "unconfirmed by the images that see it": [r["polyline_m"] for r in records if id(r) not in kept_confirmed]})


REJECTED_MAX_POINTS = 200
"""Points kept of a rejected candidate's polyline in ``stats.json`` (enough to draw it, small enough to read)."""


def _rejected_candidates(by_reason: dict[str, list[np.ndarray]]) -> list[dict[str, Any]]:
    """``rejected_candidates`` of ``projection/stats.json``: what a filter removed, its geometry and why."""
    out = []
    for reason, lines in by_reason.items():
        for line in lines:
            line = np.asarray(line, dtype=float).reshape(-1, 3)
            step = max(1, math.ceil(len(line) / REJECTED_MAX_POINTS))
            thinned = np.vstack([line[::step], line[-1:]]) if len(line) > 1 else line
            length_mm = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) * 1000.0
            out.append({"polyline_m": np.round(thinned, 5).tolist(), "reason": reason,
                        "length_mm": round(length_mm, 1)})
    return out


def _unconfirmed(record: dict, gsd_mm: float, options: ProjectionOptions) -> bool:
    """A crack wide enough to be seen in every view that the views do not confirm (``unconfirmed_width_gsd``)."""
    if not options.unconfirmed_width_gsd or record["median_width_mm"] < options.unconfirmed_width_gsd * gsd_mm:
        return False
    found = len(record["images"])
    return found <= options.unconfirmed_share * max(len(record["seen_in"]), found, 1) + 1e-9


def mesh_file(mesh_dir: Path) -> Path:
    """The mesh the mesh stage wrote (named in its stats.json), or ``mesh.ply``."""
    stats = mesh_dir / STATS_JSON
    if stats.exists():
        name = json.loads(stats.read_text(encoding="utf-8")).get("mesh_file")
        if name:
            return mesh_dir / name
    return mesh_dir / "mesh.ply"
