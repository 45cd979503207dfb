"""The ``dense`` and ``mesh`` stages: depth maps -> fused cloud -> surface mesh, in ENU metres.

``dense/`` holds the COLMAP dense workspace (``workspace/``: undistorted images, sparse
model, ``stereo/`` depth and normal maps), ``fused.ply`` (oriented, coloured cloud) and
``stats.json`` (``towerscan.dense-stats/1``). ``mesh/`` holds ``mesh.ply`` (the surface
later stages cast rays onto), ``primitive.ply`` (the fitted structure, when the job has
one) and ``stats.json`` (``towerscan.mesh-stats/1``, CONTRACTS.md).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import open3d as o3d
import pycolmap
from pydantic import BaseModel, ConfigDict, Field

from core.atomic import atomic_path, write_json_atomic
from core.errors import UserError
from core.threads import cpu_threads
from core.workspace import FRAME_IMAGES, SFM_MODEL, STATS_JSON, StageFiles
from reconstruction.dense.depth import compute_depth_maps
from reconstruction.dense.diagnose import verdict
from reconstruction.dense.fusion import FusionOptions, fuse
from reconstruction.dense.torch_backend import TorchDepthOptions
from reconstruction.dense.views import plan_views
from reconstruction.dense.workspace import undistort
from reconstruction.mesh.cleanup import decimate, fill_holes, remove_floaters, trim
from reconstruction.mesh.compare import surface_agreement
from reconstruction.mesh.poisson import auto_depth, density_threshold, octree_extent_m, poisson
from reconstruction.mesh.primitive import fit_primitive, primitive_mesh
from reconstruction.shapefit import StructureSpec

DENSE_STATS_SCHEMA = "towerscan.dense-stats/1"
MESH_STATS_SCHEMA = "towerscan.mesh-stats/1"
Positive = Annotated[float, Field(gt=0)]
DEFAULT_POISSON_DEPTH = 9
"""Octree depth when the point spacing is unknown (a ~1 m^2 section then gets ~4 mm cells)."""
POISSON_CELL_SPACINGS = 3.0
"""The Poisson octree's finest cell, in fused-point spacings (``auto_depth``; at most depth 11)."""


class DenseOptions(TorchDepthOptions):
    """Options of the ``dense`` stage (``stages: {dense: ...}`` in the job YAML): the torch backend's (the
    sweep, its cross-check and normals) and the stage's own."""

    enabled: bool = True
    """False: no depth maps (the fast mode); the mesh stage then meshes the fitted structure."""
    backend: Literal["auto", "colmap", "torch"] = "auto"
    """auto: COLMAP's CUDA PatchMatch when pycolmap has CUDA, else the torch sweep."""
    downscale: Annotated[float, Field(gt=0, le=1)] = 0.5
    """Depth maps at this fraction of the image size (accuracy checked at 0.5 on the demo mission)."""
    max_image_size: Annotated[int, Field(ge=64)] | None = None
    """Longest side of the depth maps, px; overrides ``downscale``."""
    num_sources: Annotated[int, Field(ge=1, le=10)] = 4
    fusion_min_pixels: Annotated[int, Field(ge=1)] = 2
    """Views that must agree on a fused point (see reconstruction.dense.fusion.FusionOptions)."""
    num_threads: Annotated[int, Field(ge=0)] = 0
    """CPU threads for torch and fusion (0: the batch's share of the cores, see core.threads, else all)."""


class MeshOptions(BaseModel):
    """Options of the ``mesh`` stage (``stages: {mesh: ...}``)."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["auto", "poisson", "primitive"] = "auto"
    """auto: Poisson over the dense cloud, the fitted primitive when there is no usable cloud."""
    min_points: Annotated[int, Field(ge=100)] = 5000
    """Fewer fused points than this is no usable cloud."""
    depth: Annotated[int, Field(ge=5, le=12)] | None = None
    """Poisson octree depth (default: finest cell about three point spacings)."""
    trim_sigmas: Positive = 4.0
    """Trim vertices whose Poisson density is this many robust sigmas under the median."""
    min_piece_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.01
    max_hole_edges: Annotated[int, Field(ge=0)] = 60
    max_triangles: Annotated[int, Field(ge=1000)] = 1_000_000
    compare_primitive: bool = True
    """Fit the job's structure too and report the dense mesh's distance to it."""
    num_threads: int = -1


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


def _write_atomic(path: Path, write: Callable[[Path], object]) -> Path:
    """Let ``write`` (COLMAP, Open3D: they pick the format by the suffix) make ``path`` under a temporary
    name with the same suffix, then rename it into place."""
    with atomic_path(path) as tmp:
        target = tmp.with_suffix(path.suffix)
        try:
            write(target)
            target.replace(tmp)
        finally:
            target.unlink(missing_ok=True)
    return path


def run_dense(model: pycolmap.Reconstruction, image_dir: Path, out_dir: Path, options: DenseOptions,
              log: logging.Logger, gsd_m: float | None, partial_dir: Path | None = None) -> dict[str, Any]:
    """Undistort, depth maps, fusion into ``out_dir``; return the stats (also written to ``stats.json``).

    ``gsd_m``: the images' ground sample distance as the sfm stage measured it (None: unknown).
    ``partial_dir``: the partial area (:mod:`core.partial`) finished depth maps are saved to and a rerun
    after a kill takes them back from (``reused_items``: the view passes it took)."""
    begin = time.perf_counter()
    timings: dict[str, float] = {}
    stats: dict[str, Any] = {"schema": DENSE_STATS_SCHEMA, "enabled": options.enabled, "points": 0,
                             "messages": [], "views": [], "reused_items": 0}
    if not options.enabled:
        stats["timings_s"] = {"total": 0.0}
        write_json_atomic(out_dir / STATS_JSON, stats)
        return stats
    longest = max(max(c.width, c.height) for c in model.cameras.values())
    size = options.max_image_size or max(64, round(longest * options.downscale))
    workspace = undistort(model, image_dir, out_dir / "workspace", max_image_size=min(size, longest))
    timings["undistort"] = time.perf_counter() - begin
    step = time.perf_counter()
    plans, problems = plan_views(workspace.model(), num_sources=options.num_sources)
    stats["messages"].extend(problems)
    threads = cpu_threads(options.num_threads)
    torch_options = options.model_copy(update={"num_threads": max(threads, 0)})
    maps = compute_depth_maps(workspace, plans, options.backend, torch_options, log, partial_dir) if plans else None
    timings["depth"] = time.perf_counter() - step
    camera = next(iter(workspace.model().cameras.values()))
    stats.update(backend=maps.backend if maps else None, device=maps.device if maps else None,
                 images=model.num_reg_images(), depth_size_px=[camera.width, camera.height],
                 point_spacing_m=gsd_m and gsd_m * longest / max(camera.width, camera.height))
    if maps is not None:
        for plan, quality in zip(plans, maps.qualities, strict=False):
            message = verdict(quality)
            if message:
                stats["messages"].append(message)
            stats["views"].append({"image": plan.name, "sources": len(plan.sources),
                                   "depth_range_m": [round(v, 4) for v in plan.depth_range],
                                   "textured": round(quality.textured, 4), "valid": round(quality.valid, 4),
                                   "sharpness_ratio": round(quality.sharpness_ratio, 3)})
        stats.update(maps_written=len(maps.written), depth_megapixels=round(maps.megapixels, 4),
                     depth_timings_s=maps.timings_s, reused_items=maps.reused)
        if maps.megapixels:
            stats["depth_s_per_megapixel"] = round(timings["depth"] / maps.megapixels, 3)
    for message in stats["messages"]:
        log.warning("dense: %s", message)
    step = time.perf_counter()
    if maps is not None and maps.written:
        fusion = FusionOptions(min_num_pixels=options.fusion_min_pixels, num_threads=threads if threads > 0 else -1)
        _write_atomic(out_dir / "fused.ply", lambda path: stats.update(points=fuse(workspace, maps.written, path,
                                                                                      fusion)))
    else:
        stats["messages"].append(f"{image_dir}: no view gave a valid depth map, so there is no dense cloud")
        log.warning("dense: %s", stats["messages"][-1])
    timings["fusion"] = time.perf_counter() - step
    timings["total"] = time.perf_counter() - begin
    stats["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
    write_json_atomic(out_dir / STATS_JSON, stats)
    log.info("dense: %d maps, %d fused points in %.1f s", stats.get("maps_written", 0), stats["points"],
             timings["total"])
    return stats


def _sfm_gsd_m(sfm_dir: Path) -> float | None:
    """The GSD the sfm stage measured and recorded (``sfm/stats.json`` ``gsd_mm``), in m/px."""
    gsd_mm = StageFiles(sfm_dir).read_stats().get("gsd_mm")
    return None if gsd_mm is None else gsd_mm / 1000.0


def dense_stage(sfm_dir: Path, frames_dir: Path, out_dir: Path, options: DenseOptions,
                log: logging.Logger, partial_dir: Path | None = None) -> list[Path]:
    """Dense depth and fusion over the georegistered SfM model (``sfm/model``) of the frames' images.

    ``partial_dir``: where finished depth maps are kept for a rerun after a kill (:func:`run_dense`)."""
    run_dense(pycolmap.Reconstruction(sfm_dir / SFM_MODEL), frames_dir / FRAME_IMAGES, out_dir, options, log,
              _sfm_gsd_m(sfm_dir), partial_dir)
    return _files(out_dir)


def _write_mesh(path: Path, mesh: o3d.geometry.TriangleMesh) -> Path:
    def write(target: Path) -> None:
        if not o3d.io.write_triangle_mesh(str(target), mesh, write_ascii=False):
            raise OSError(f"{path}: could not write the mesh")

    return _write_atomic(path, write)


def _poisson_mesh(cloud_path: Path, spacing_m: float | None, options: MeshOptions,
                  stats: dict[str, Any]) -> o3d.geometry.TriangleMesh:
    """Poisson, density trim, floaters, small holes, decimation; the steps' figures go into ``stats``."""
    begin = time.perf_counter()
    cloud = o3d.io.read_point_cloud(str(cloud_path))
    depth = options.depth or (auto_depth(cloud, POISSON_CELL_SPACINGS * spacing_m) if spacing_m
                              else DEFAULT_POISSON_DEPTH)
    mesh, densities = poisson(cloud, depth, cpu_threads(options.num_threads))
    # The steps' times apart: the solve grows with the points and the octree, the clean-up with the raw
    # triangles, and the decimation only runs past max_triangles (the cost model fits each on its own).
    timings = {"solve": time.perf_counter() - begin}
    stats["poisson"] = {"depth": depth, "cell_m": round(octree_extent_m(cloud) / 2**depth, 6),
                        "raw_triangles": len(mesh.triangles), "timings_s": {"solve": round(timings["solve"], 3)}}
    if len(mesh.triangles) == 0:  # e.g. a cloud without usable normals: Poisson has nothing to integrate
        return mesh
    step = time.perf_counter()
    threshold = density_threshold(densities, options.trim_sigmas)
    mesh = trim(mesh, densities >= threshold)
    mesh, pieces = remove_floaters(mesh, options.min_piece_fraction)
    mesh, added, non_manifold = fill_holes(mesh, options.max_hole_edges)
    timings["cleanup"], step = time.perf_counter() - step, time.perf_counter()
    cleaned = len(mesh.triangles)
    mesh = decimate(mesh, options.max_triangles)
    timings["decimate"] = time.perf_counter() - step
    stats["poisson"].update(density_threshold=round(threshold, 4), vertices_trimmed=int((densities < threshold).sum()),
                            floaters_removed=pieces, hole_triangles_added=added,
                            non_manifold_triangles_removed=non_manifold, cleaned_triangles=cleaned,
                            decimated_from=cleaned if cleaned > options.max_triangles else 0,
                            timings_s={k: round(v, 3) for k, v in timings.items()})
    return mesh


def _sparse_points(model: pycolmap.Reconstruction) -> np.ndarray:
    return np.array([p.xyz for p in model.points3D.values() if p.track.length() >= 3]).reshape(-1, 3)


def _mesh_method(cloud_path: Path, dense: dict[str, Any], options: MeshOptions, stats: dict[str, Any]) -> str:
    """``poisson`` or ``primitive``: the option's, or by the dense cloud's size for ``auto`` (said in stats)."""
    points = int(dense.get("points", 0))
    method = options.method
    if method == "auto":
        method = "poisson" if points >= options.min_points else "primitive"
        if method == "primitive":
            reasons = "; ".join(dense.get("messages", [])[-3:]) or "dense stage disabled"
            stats["messages"].append(f"{cloud_path}: {points} fused point(s), under {options.min_points} "
                                     f"({reasons}); meshing the fitted structure instead")
    return method


def _fitted_primitive(structure: StructureSpec, cloud_path: Path, points: int, model: pycolmap.Reconstruction,
                      options: MeshOptions, stats: dict[str, Any]) -> o3d.geometry.TriangleMesh:
    """The structure fitted to the dense cloud (the sparse points without a usable one), as a mesh."""
    dense_enough = points >= options.min_points
    fit_points = np.asarray(o3d.io.read_point_cloud(str(cloud_path)).points) if dense_enough else _sparse_points(model)
    fit = fit_primitive(structure, fit_points)
    stats["fit"] = {"type": structure.type, "params": fit.params(), "residual_rms_m": fit.shape.residual_rms_m,
                    "inliers": fit.shape.inliers, "points": "dense" if dense_enough else "sparse"}
    return primitive_mesh(fit)


def run_mesh(dense_dir: Path, model: pycolmap.Reconstruction, structure: StructureSpec | None, out_dir: Path,
             options: MeshOptions, log: logging.Logger, gsd_m: float | None) -> dict[str, Any]:
    """The surface mesh into ``out_dir`` (see the module docstring); return the stats.

    ``gsd_m``: the images' ground sample distance as the sfm stage measured it (None: unknown)."""
    begin = time.perf_counter()
    timings: dict[str, float] = {}
    dense = json.loads((dense_dir / STATS_JSON).read_text(encoding="utf-8"))
    cloud_path = dense_dir / "fused.ply"
    points = int(dense.get("points", 0))
    stats: dict[str, Any] = {"schema": MESH_STATS_SCHEMA, "dense_points": points, "coverage": None, "messages": []}
    method = _mesh_method(cloud_path, dense, options, stats)
    if method == "poisson" and points == 0:
        raise UserError(f"{cloud_path}: no dense points to mesh ({'; '.join(dense.get('messages', [])[-3:])}); "
                        "set stages.mesh.method: primitive to mesh the fitted structure")
    mesh = None
    if method == "poisson":
        step = time.perf_counter()
        mesh = _poisson_mesh(cloud_path, dense.get("point_spacing_m"), options, stats)
        timings["poisson"] = time.perf_counter() - step
        if len(mesh.triangles) == 0:
            stats["messages"].append(f"{cloud_path}: the Poisson mesh is empty after trimming")
            if options.method == "poisson" or structure is None:
                raise UserError(stats["messages"][-1] + "; set stages.mesh.method: primitive (the job needs a "
                                "structure) or lower stages.mesh.trim_sigmas")
            method, mesh = "primitive", None
    if method == "primitive" and structure is None:
        raise UserError(f"{dense_dir}: no usable dense cloud and the job has no structure to fit; "
                        + "; ".join(stats["messages"] + dense.get("messages", [])[-3:]))
    fitted = None
    if structure is not None and (method == "primitive" or options.compare_primitive):
        step = time.perf_counter()
        fitted = _fitted_primitive(structure, cloud_path, points, model, options, stats)
        _write_mesh(out_dir / "primitive.ply", fitted)
        timings["primitive"] = time.perf_counter() - step
    if method == "primitive":
        mesh = fitted
    assert mesh is not None  # poisson gave one, or primitive had a structure (checked above)
    if fitted is not None and method == "poisson" and gsd_m:
        step = time.perf_counter()
        agreement = surface_agreement(mesh, fitted, model, tolerance_m=3.0 * gsd_m)
        stats["primitive_distance_m"] = {"median": agreement["median_m"], "p95": agreement["p95_m"]}
        stats["coverage"] = {"completeness": agreement["completeness"], "tolerance_m": 3.0 * gsd_m,
                             "imaged_area_m2": agreement["imaged_area_m2"], "min_views": 2,
                             "reference": "primitive"}
        timings["compare"] = time.perf_counter() - step
    _write_mesh(out_dir / "mesh.ply", mesh)
    stats.update(method=method, vertices=len(mesh.vertices), triangles=len(mesh.triangles),
                 area_m2=float(mesh.get_surface_area()), mesh_file="mesh.ply",
                 primitive_file="primitive.ply" if fitted is not None else None)
    timings["total"] = time.perf_counter() - begin
    stats["timings_s"] = {k: round(v, 3) for k, v in timings.items()}
    for message in stats["messages"]:
        log.warning("mesh: %s", message)
    write_json_atomic(out_dir / STATS_JSON, stats)
    log.info("mesh: %s, %d triangles in %.1f s", method, stats["triangles"], timings["total"])
    return stats


def mesh_stage(sfm_dir: Path, dense_dir: Path, out_dir: Path, structure: StructureSpec | None,
               options: MeshOptions, log: logging.Logger) -> list[Path]:
    """Surface mesh of the dense cloud (or the fitted structure) into ``mesh/``."""
    run_mesh(dense_dir, pycolmap.Reconstruction(sfm_dir / SFM_MODEL), structure, out_dir, options, log,
             _sfm_gsd_m(sfm_dir))
    return _files(out_dir)
