"""The ``report`` stage: ``report/report.pdf``, ``model.glb``, ``cracks.csv``, ``cracks.geojson`` and
``stats.json`` (what it drew and its steps' times, like every stage's).

:func:`report` writes the report of a workspace (the pipeline's ``towerscan report -w WORK/``
and its report stage call it with what the job says). It reads only what earlier stages wrote
(see :mod:`reports.inputs`) and measures nothing.
"""

from __future__ import annotations

import io
import logging
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict, Field

from core.atomic import atomic_dir, write_bytes_atomic, write_json_atomic
from core.workspace import STATS_JSON, StageName, Workspace
from reports.compare import Tolerances, compare
from reports.elevation import elevation_figure, mesh_coverage, plan_coverage, surface_map
from reports.exports import write_csv, write_geojson
from reports.glb import glb_bytes
from reports.inputs import CrackEditor, ReportInputs, default_plan, load_inputs
from reports.meshes import decimate, load_mesh, vertex_colours
from reports.pdf import ReportContent, write_pdf
from reports.rating import severity_key
from reports.spec import ReportJob
from reports.texture import Texture, View, texture_mesh
from reports.views3d import views_figure

log = logging.getLogger("towerscan.report")
REPORT_STATS_SCHEMA = "towerscan.report-stats/1"


class ReportOptions(BaseModel):
    """Options of the ``report`` stage (job YAML ``stages: {report: {...}}``); paths relative to the workspace."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    plan: Path | None = None
    """The flight plan's ``plan.json``; default ``plan.json`` or ``plan/plan.json`` in the workspace."""
    joints_m: list[Annotated[float, Field(ge=0)]] = []
    """Heights of horizontal joints (precast segments, tower flanges) to draw on the map."""
    glb_max_triangles: Annotated[int, Field(ge=100)] = 200_000
    """The mesh in model.glb is decimated to this many triangles (a browser opens ~200 k easily)."""
    crack_tube_radius_mm: Annotated[float, Field(gt=0)] = 10.0
    """Least radius of a crack's tube in model.glb, so that fine cracks are visible."""
    texture: bool = True
    """Photo-texture model.glb's mesh from the registered images (else it keeps vertex colours or grey)."""
    texture_max_px: Annotated[int, Field(ge=64, le=16384)] = 8192
    """Largest side of the texture atlas: texels are about the GSD, coarser where the atlas would exceed it."""
    crops_per_crack: Annotated[int, Field(ge=0)] = 2
    """Image crops in each crack's detail block."""
    figure_dpi: Annotated[int, Field(ge=50, le=600)] = 170
    compare_distance_m: Annotated[float, Field(gt=0)] = 0.05
    """Cracks of two inspections closer than this (median distance) are the same crack."""
    compare_length_mm: Annotated[float, Field(ge=0)] = 20.0
    compare_length_rel: Annotated[float, Field(ge=0)] = 0.05
    compare_width_mm: Annotated[float, Field(ge=0)] = 0.05


def _png(fig: object, dpi: int) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)  # type: ignore[attr-defined]
    return buffer.getvalue()


def _resolve(path: Path | None, root: Path) -> Path | None:
    return None if path is None else (path if path.is_absolute() else root / path)


def report_reads(workspace_dir: Path, job: ReportJob | None, options: ReportOptions) -> list[Path]:
    """The files a report reads besides the stage folders and the job's images: ``review.yaml`` (listed
    whether or not it exists), the flight plan and the previous inspection's ``cracks.json`` where there are."""
    workspace = Workspace(Path(workspace_dir))
    plan = _resolve(options.plan, workspace.root) or default_plan(workspace)
    previous = job.report.previous if job is not None else None
    return [path for path in (workspace.review_yaml, plan, previous) if path is not None]


def _timed(label: str, timings: dict[str, float], start: float) -> float:
    now = time.perf_counter()
    timings[label] = round(now - start, 3)
    log.debug("report: %s in %.1f s", label, now - start)
    return now


def write_report(inputs: ReportInputs, out_dir: Path, options: ReportOptions,
                 views: dict[str, View] | None = None) -> list[Path]:
    """Write the four report files of ``inputs`` into ``out_dir``; return their paths.

    ``views``: the registered cameras by image name (the sfm model), from which model.glb's mesh is textured.
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()
    classes = inputs.rating_classes
    gsd = inputs.gsd_mm
    cracks = sorted(inputs.cracks, key=lambda c: severity_key(c, classes, gsd))
    frame = surface_map(inputs.structure, inputs.plan, inputs.all_cracks)
    coverage = mesh_coverage(inputs.mesh_stats) or (plan_coverage(inputs.plan) if inputs.plan is not None else None)
    if coverage is None:
        inputs.missing.append("coverage: neither mesh/stats.json nor a plan gives it; no area is shaded as not "
                              "inspected")
    rejected = (inputs.projection_stats or {}).get("rejected_candidates", [])
    fig, artists, note = elevation_figure(cracks, classes, gsd, frame, coverage, list(options.joints_m),
                                          rejected=rejected)
    map_png = _png(fig, options.figure_dpi)
    start = _timed("map", timings, start)

    mesh = load_mesh(inputs.mesh_path) if inputs.mesh_path is not None else None
    views_png = _png(views_figure(mesh, cracks, classes, gsd), options.figure_dpi) if (mesh or cracks) else None
    start = _timed("3d views", timings, start)

    changes = None
    tolerances = Tolerances(options.compare_distance_m, options.compare_length_mm, options.compare_length_rel,
                            options.compare_width_mm)
    if inputs.previous is not None:
        changes = compare(cracks, inputs.previous["cracks"], tolerances)
    tolerance_text = (f"Paired when closer than {tolerances.distance_m * 1000:.0f} mm (median distance); grown when "
                      f"the length grew by more than {tolerances.length_mm:g} mm or {100 * tolerances.length_rel:g} "
                      f"%, or the maximum width by more than {tolerances.width_mm:g} mm or twice the combined width "
                      f"uncertainty.")
    content = ReportContent(inputs, classes, cracks, map_png, note, len(artists), views_png, changes,
                            options.crops_per_crack, tolerance_text)
    written = [write_pdf(out_dir / "report.pdf", content)]
    start = _timed("pdf", timings, start)

    small = decimate(mesh, options.glb_max_triangles) if mesh is not None else None
    start = _timed("decimate", timings, start)
    texture = None
    if small is not None and options.texture and views:
        texture = glb_texture(small, views, inputs, options)
        if texture is None:
            inputs.missing.append("texture: none of the registered images was found; model.glb is not textured")
        start = _timed("texture", timings, start)
    colours = vertex_colours(small) if small is not None and texture is None else None
    centres = np.array([view.centre for view in views.values()]) if views else None
    written.append(write_bytes_atomic(out_dir / "model.glb", glb_bytes(
        small, cracks, classes, gsd, inputs.origin, dict(inputs.review.spec.notes), options.crack_tube_radius_mm,
        colours, texture, centres)))
    start = _timed("glb", timings, start)
    written.append(write_csv(out_dir / "cracks.csv", cracks, classes, gsd, inputs.review, inputs.origin))
    if inputs.origin is not None:
        written.append(write_geojson(out_dir / "cracks.geojson", cracks, classes, gsd, inputs.review, inputs.origin))
    _timed("exports", timings, start)
    written.append(write_json_atomic(out_dir / STATS_JSON, {
        "schema": REPORT_STATS_SCHEMA, "cracks": len(cracks), "rejected_on_review": len(inputs.rejected),
        "mesh_triangles": len(mesh.faces) if mesh is not None else 0,
        "glb_triangles": len(small.faces) if small is not None else 0,
        "texture": None if texture is None else {"size_px": list(texture.size), "texel_mm": round(texture.texel_mm, 4),
                                                 "images": texture.views_used},
        "timings_s": timings}))
    log.info("report: %d crack(s) reported, %d rejected on review; %s", len(cracks), len(inputs.rejected),
             ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    return written


def report_inputs(workspace_dir: Path, job: ReportJob | None, options: ReportOptions,
                  edit_cracks: CrackEditor | None = None) -> ReportInputs:
    """What the report of a workspace reads, as :func:`report` loads it (the review page reads the same)."""
    root = Path(workspace_dir)
    return load_inputs(root, job=job, plan_path=_resolve(options.plan, root), edit_cracks=edit_cracks)


def glb_texture(small: trimesh.Trimesh, views: dict[str, View], inputs: ReportInputs,
                options: ReportOptions) -> Texture | None:
    """The photo texture of model.glb's mesh ``small`` from ``views``, texels at the inputs' GSD (None when no view
    has an image): what :func:`write_report` puts in model.glb."""
    return texture_mesh(small.vertices, small.faces, small.vertex_normals, views, inputs.image_path, inputs.gsd_mm,
                        options.texture_max_px)


def report(workspace_dir: Path, job: ReportJob | None, options: ReportOptions, out_dir: Path | None = None,
           atomic: bool = True, views: dict[str, View] | None = None,
           edit_cracks: CrackEditor | None = None) -> list[Path]:
    """Write the report of a workspace into ``out_dir`` (default ``WORK/report/``); return the paths written.

    ``atomic``: the folder is replaced whole (never left half-written); the runner, which writes into a
    temporary folder of its own, passes False. ``views``: see :func:`write_report`; ``edit_cracks``: applies
    the review's merges and splits (see :func:`reports.inputs.load_inputs`).
    """
    workspace = Workspace(Path(workspace_dir))
    out_dir = Path(out_dir) if out_dir is not None else workspace.stage_dir(StageName.REPORT)
    inputs = report_inputs(workspace.root, job, options, edit_cracks)
    if not atomic:
        return write_report(inputs, out_dir, options, views)
    with atomic_dir(out_dir) as tmp:
        written = write_report(inputs, tmp, options, views)
    return [out_dir / path.name for path in written]
