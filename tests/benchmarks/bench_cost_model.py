"""Cost model of the job chain (issue 25, item 7): per-stage cost per image and per megapixel, fitted and
extrapolated to the planner's 130-m tower.

For each job size (stops x image scale) the packaged ``tower_section`` scene is widened to 205 degrees
(16 columns x 6 rows of stops, 3 shots each), the flight is planned, simulated once at that scale and cut
to ``3 x stops`` images, and the job chain runs stage by stage in a fresh process (so the CNN, torch and
COLMAP start cold in every size, as in a real job). Per stage: wall seconds (the manifest's ``duration_s``,
the sub-steps from ``stats.json``'s ``timings_s``) and CPU seconds (``resource.getrusage``, self and
children, around the stage), and a fixed single-threaded workload's time before and after it (the machine's
speed at the time: a shared VM's drifts). SfM is forced to the matcher the tower gets (``spatial``: more than
``exhaustive_max_images`` images with positions, stills), so the small jobs match the way the big one would.

Each cost is then fitted as ``a + sum(b_i x_i)`` (non-negative least squares) over the training sizes, the
``x_i`` being what the code makes the cost grow with; a per-image (per-pair) term stands next to the per-pixel
one where a small job's time is mostly per-item overhead:

- frames: raw images x MP (sharpness of every shot of a burst);
- sfm extract: images, images x MP as SIFT sees it (COLMAP scales to ``max_image_size`` = 2000 px);
- sfm match: pairs, pairs x (keypoints / 1000)^2 (spatial matching with 20 neighbours: about 10 new pairs per
  image, linear in N, not all pairs; a pair's descriptor matching is quadratic in the keypoints);
- sfm map: observations x N^0.3 (incremental mapping grew as N^1.22-1.42 in bench_chunked_sfm;
  docs/scale-out.md), per band of the chunked tower, plus a serial merge;
- dense: images, pixel x plane hypotheses of the torch plane sweep (counted by wrapping its ``_plane_count``;
  the planes grow with the image width up to ``max_planes``);
- mesh: the Poisson solve with the fused points and the raw triangles (the octree's surface cells), fitted also
  on each size's cloud solved again 1-4 octree levels coarser (``poisson_probes``: the points apart from the
  cells, which auto_depth makes grow together), the clean-up with the raw triangles, the decimation with the
  triangles it starts from (only past ``max_triangles``), the rest (primitive fit, comparison, writing) with the
  points and the triangles; carried to the tower as points per point spacing^2 and raw triangles per octree
  cell^2 over its surface;
- report: the texture with images x MP (each image is read once) and the atlas' texels, fitted also on the GLB
  mesh textured again from every 2nd and 4th image (``texture_probes``: the same atlas), the mesh steps
  (3-D views, decimation, GLB) with the mesh's triangles, the rest (map, PDF, exports) with the images;
- segmentation: images, images x MP; projection, sfm georegister and the rest of sfm: images.

A further size checks the fit (within 20 % per stage and in total), then the tower is predicted on one
2-core machine like this one, 8 machines of 16 cores and 8 machines of 16 cores with one GPU each, under
the assumptions printed with it (``--efficiency``, ``--gpu-speedup``, ``--gpu-sift-speedup``).

usage: python tests/benchmarks/bench_cost_model.py [-w WORK] [--sizes 24@0.3,48@0.5,96@0.3,24@0.5,72@0.4]
       [--check 60@0.45]
       [--reuse] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.optimize import nnls

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # run as a script from anywhere: the repository's packages come first
    sys.path.insert(0, str(REPO))

STAGES = ["frames", "sfm", "dense", "mesh", "segmentation", "projection", "report"]
SHOTS_PER_STOP = 3
ROWS_PER_COLUMN = 6
SCENE_AZIMUTH_DEG = (0.0, 205.0)
"""16 columns of 6 rows with the tower section's camera: room for the largest default size, 96 stops."""
SIFT_MAX_IMAGE_SIZE = 2000
SIFT_MAX_FEATURES = 8192
MAP_EXTRA_EXPONENT = 0.3
"""Mapping time ~ observations x N^0.3, i.e. N^1.3 at a fixed keypoint count (bench_chunked_sfm: 1.22-1.42)."""
MERGE_TO_MAP = 3.1 / 9.8
"""Chunk merge (re-triangulation + one global BA) against a single run's map time, bench_chunked_sfm at 159
images (docs/scale-out.md); applied to the single-run map model at the tower's size: the pessimistic end."""
DENSE_DOWNSCALE = 0.5
REFINE_PLANES = 9
MAX_PLANES = 192
TOWER_SPEC: dict[str, Any] = {
    # tests/test_planner.py's 130-m cylinder: 40 x 710 stops, 3 shots each = 85,200 images.
    "structure": {"type": "cylinder", "base_radius_m": 1.75, "height_m": 130.0},
    "camera": "seed002_apsc_85mm",
    "mission": {"standoff_m": 2.0, "overlap": 0.5, "vertical_overlap": 0.5, "allow_above_ceiling": True},
}
TOWER_CHUNK_HEIGHT_M = 10.0
TOWER_CHUNK_OVERLAP_M = 0.6


@dataclass(frozen=True)
class Size:
    """One job size: stops (selected frames) and the simulated image scale."""

    stops: int
    scale: float

    @property
    def label(self) -> str:
        return f"{self.stops}@{self.scale:g}"

    @classmethod
    def parse(cls, text: str) -> Size:
        stops, scale = text.split("@")
        return cls(int(stops), float(scale))


# --------------------------------------------------------------------------------------------------------------
# Measuring one size (runs in its own process: --worker)
# --------------------------------------------------------------------------------------------------------------

def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def speed_probe_s(repeats: int = 5) -> float:
    """Seconds of a fixed single-threaded workload (a sort and an FFT), the median of ``repeats``: how fast this
    machine runs right now, recorded before and after each stage. On the shared VM the same job's stage times
    differ by up to 1.7x between runs (docs/scale-out.md); the probe shows the machine's own speed drifting."""
    rng = np.random.default_rng(0)
    values, image = rng.random(3_000_000), rng.random((1024, 1024))
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        np.sort(values)
        np.fft.fft2(image)
        times.append(time.perf_counter() - begin)
    return float(np.median(times))


def poisson_probes(root: Path, depth: int) -> list[dict[str, float]]:
    """The Poisson solve of the size's own fused cloud again at one to four octree levels coarser: the same
    points over 4 to 256 times fewer cells. At ``auto_depth`` the points and the octree's cells grow together
    (a cell of 3 point spacings), so the sizes alone cannot tell the solve's cost per point from its cost per
    cell; the tower's depth is capped at 11, with some 10^5 points per cell, where only the first matters."""
    import open3d as o3d

    from reconstruction.mesh.poisson import poisson

    probes = []
    for coarser in range(depth - 1, max(depth - 5, 1), -1):
        begin = time.perf_counter()
        cloud = o3d.io.read_point_cloud(str(root / "dense" / "fused.ply"))  # as the stage's solve, read included
        mesh, _ = poisson(cloud, coarser, num_threads=2)
        probes.append({"depth": coarser, "points": len(cloud.points), "raw_triangles": len(mesh.triangles),
                       "solve_s": time.perf_counter() - begin})
    return probes


def texture_probes(root: Path) -> list[dict[str, float]]:
    """The report's texture of the size's GLB mesh again from every 2nd and every 4th registered image: the same
    atlas (its texels are set by the surface and the GSD) from half and a quarter of the images. In the sizes
    the texels and the images' pixels grow together, so the sizes alone cannot tell the texture's cost per
    image pixel (each image is read and sampled once) from its cost per texel."""
    from core.workspace import Workspace
    from pipeline.chain import report_job, report_views
    from pipeline.job import load_job
    from reports.inputs import load_inputs
    from reports.meshes import decimate, load_mesh
    from reports.stage import ReportOptions, glb_texture

    options = ReportOptions()
    inputs = load_inputs(root, report_job(load_job(root / "job.yaml")))
    views = report_views(Workspace(root)) or {}
    if inputs.mesh_path is None or not views:
        return []
    small = decimate(load_mesh(inputs.mesh_path), options.glb_max_triangles)
    names = sorted(views)
    probes = []
    for step in (2, 4):
        subset = {name: views[name] for name in names[::step]}
        begin = time.perf_counter()
        texture = glb_texture(small, subset, inputs, options)
        if texture is not None:
            probes.append({"images": len(subset), "texels": texture.size[0] * texture.size[1],
                           "texture_s": time.perf_counter() - begin})
    return probes


def write_scene(path: Path) -> Path:
    """The packaged tower section with its region widened to ``SCENE_AZIMUTH_DEG`` (same cracks, surface)."""
    from workflows.demo import packaged_scene

    scene = yaml.safe_load(packaged_scene().read_text())
    scene["region"]["azimuth_deg"] = list(SCENE_AZIMUTH_DEG)
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    return path


def count_planes() -> tuple[list[tuple[int, int]], Callable[[], None]]:
    """Wrap the plane sweep's plane count: returns the recorded (pixels at the sweep's level, planes) per call
    and an undo. The dense cost is pixels x hypotheses, and the hypotheses grow with the image width."""
    from reconstruction.dense import planesweep

    original = planesweep._plane_count
    recorded: list[tuple[int, int]] = []

    def recording(ref: Any, sources: Any, near: float, far: float, options: Any) -> int:
        planes = original(ref, sources, near, far, options)
        height, width = ref.gray.shape
        recorded.append((int(height * width), int(planes)))
        return planes

    planesweep._plane_count = recording

    def undo() -> None:
        planesweep._plane_count = original

    return recorded, undo


def sfm_database_figures(database: Path) -> dict[str, float]:
    """Mean keypoints per image and matched pairs, read from COLMAP's database."""
    with sqlite3.connect(f"file:{database}?mode=ro", uri=True) as db:
        keypoints = db.execute("SELECT AVG(rows) FROM keypoints").fetchone()[0] or 0.0
        pairs = db.execute("SELECT COUNT(*) FROM matches").fetchone()[0]
        verified = db.execute("SELECT COUNT(*) FROM two_view_geometries WHERE rows > 0").fetchone()[0]
    return {"keypoints_mean": float(keypoints), "pairs": int(pairs), "verified_pairs": int(verified)}


def measure_size(root: Path, size: Size) -> dict[str, Any]:
    """Plan, simulate and run one job size in ``root``; return its measurements (also ``root/measure.json``)."""
    from flightplan.plan_stage import plan_inspection
    from flightplan.spec import load_inspection_spec
    from pipeline.chain import run_job_file
    from simulator.simulate import simulate
    from workflows.demo import simulated_job_document

    root.mkdir(parents=True, exist_ok=True)
    scene = write_scene(root / "scene.yaml")
    spec = load_inspection_spec(scene)
    load_before = os.getloadavg()
    begin = time.perf_counter()
    plan, _ = plan_inspection(spec, root / "plan", source=str(scene))
    if size.stops > plan.derived.stops:
        raise SystemExit(f"{size.label}: the scene has only {plan.derived.stops} stops")
    simulate(root / "plan" / "plan.json", scene, root / "data", scale=size.scale, masks=True,
             max_images=size.stops * SHOTS_PER_STOP)
    simulate_s = time.perf_counter() - begin
    document = simulated_job_document(spec, f"cost-{size.stops}-s{size.scale:g}", "data/images", "data/flight_log.csv")
    # The tower's matcher: spatial (over exhaustive_max_images, positions, stills), also for the small jobs.
    document["stages"] = {"sfm": {"matching": "spatial"}}
    job_path = root / "job.yaml"
    job_path.write_text(yaml.safe_dump(document, sort_keys=False))

    planes, undo = count_planes()
    cpu_s: dict[str, float] = {}
    speed_s: dict[str, float] = {}
    try:
        for stage in STAGES:
            probe_before = speed_probe_s()
            before = cpu_seconds()
            manifest = run_job_file(job_path, root, until=stage)
            cpu_s[stage] = cpu_seconds() - before
            speed_s[stage] = (probe_before + speed_probe_s()) / 2
    finally:
        undo()
    wall_s = {stage: float(manifest["stages"][stage].get("duration_s") or 0.0) for stage in STAGES}

    def stats(stage: str) -> dict[str, Any]:
        path = root / stage / "stats.json"
        return json.loads(path.read_text()) if path.exists() else {}

    frames, sfm, dense, mesh = stats("frames"), stats("sfm"), stats("dense"), stats("mesh")
    segmentation, projection, report = stats("segmentation"), stats("projection"), stats("report")
    poisson = mesh.get("poisson", {})
    probes = poisson_probes(root, int(poisson["depth"])) if poisson.get("depth") else []
    textures = texture_probes(root)
    texture_size = (report.get("texture") or {}).get("size_px") or [0, 0]
    camera = spec.camera
    width, height = round(camera.width_px * size.scale), round(camera.height_px * size.scale)
    depth_width, depth_height = dense.get("depth_size_px") or [0, 0]
    sweep_work = sum(pixels * count for pixels, count in planes)
    refine_work = REFINE_PLANES * depth_width * depth_height * len(planes)
    result = {
        "size": size.label, "stops": size.stops, "scale": size.scale,
        "raw_images": frames.get("inputs"), "images": frames.get("selected"), "width_px": width,
        "height_px": height, "megapixels": width * height / 1e6,
        "sift_megapixels": sift_megapixels(width, height),
        "registered": sfm.get("registered"), "matching": sfm.get("matching"),
        "sparse_points": sfm.get("points"), "mean_track_length": sfm.get("mean_track_length"),
        "observations": (sfm.get("points") or 0) * (sfm.get("mean_track_length") or 0.0),
        **sfm_database_figures(root / "sfm" / "database.db"),
        "sub_timings_s": {"sfm": sfm.get("timings_s", {}), "mesh": poisson.get("timings_s", {}),
                          "report": report.get("timings_s", {})},
        "dense_images": dense.get("images"), "depth_size_px": [depth_width, depth_height],
        "sweep_calls": len(planes), "planes_mean": float(np.mean([c for _, c in planes])) if planes else 0.0,
        "sweep_width_px": depth_width / 2, "plane_pixels_g": (sweep_work + refine_work) / 1e9,
        "fused_points": dense.get("points"), "point_spacing_m": dense.get("point_spacing_m"),
        "mesh_area_m2": mesh.get("area_m2"), "mesh_triangles": mesh.get("triangles"),
        "poisson_depth": poisson.get("depth"), "poisson_cell_m": poisson.get("cell_m"),
        "raw_triangles": poisson.get("raw_triangles", 0), "cleaned_triangles": poisson.get("cleaned_triangles", 0),
        "decimated_from": poisson.get("decimated_from", 0),
        "texels": texture_size[0] * texture_size[1], "report_mesh_triangles": report.get("mesh_triangles", 0),
        "segmented": segmentation.get("images"), "projected": projection.get("images"),
        "rays": projection.get("rays"), "cracks": projection.get("cracks"),
        "poisson_probes": probes, "texture_probes": textures,
        "wall_s": wall_s, "cpu_s": cpu_s, "speed_s": speed_s, "simulate_s": simulate_s,
        "load_before": load_before, "load_after": os.getloadavg(),
    }
    (root / "measure.json").write_text(json.dumps(result, indent=1))
    return result


def sift_megapixels(width: int, height: int) -> float:
    """Megapixels SIFT works at: COLMAP scales an image down to ``max_image_size`` on its longest side."""
    factor = min(1.0, SIFT_MAX_IMAGE_SIZE / max(width, height))
    return round(width * factor) * round(height * factor) / 1e6


# --------------------------------------------------------------------------------------------------------------
# The model: components, regressors, fit
# --------------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Component:
    """One fitted cost ``a + sum(b_i x_i)``: its stage, what its time grows with, how it parallelises."""

    name: str
    stage: str
    grows_with: list[str]
    regressors: Callable[[dict[str, Any]], list[float]]
    time_s: Callable[[dict[str, Any]], float]
    scaling: str
    """cluster: fans out over every node's cores (Ray tasks per image); node: the cores of the one node the
    stage task runs on; serial: one process (no gain from more cores than measured here); bands: SfM map."""
    gpu: str = ""
    probes: Callable[[dict[str, Any]], list[tuple[list[float], float]]] | None = None
    """Further (regressors, seconds) rows a size measured besides its run (the Poisson probes)."""
    """'cnn' (torch: depth sweep, segmentation CNN) or 'sift' (pycolmap-cuda extraction and matching)."""


def _part(stage: str, *names: str) -> Callable[[dict[str, Any]], float]:
    """Seconds of the named sub-steps of ``stage`` (its stats.json ``timings_s``), summed."""
    return lambda m: sum(float(m["sub_timings_s"][stage].get(name, 0.0)) for name in names)


def _rest(stage: str, *names: str) -> Callable[[dict[str, Any]], float]:
    """Seconds of ``stage`` outside the named sub-steps (set-up, loading, writing)."""
    return lambda m: max(0.0, m["wall_s"][stage] - _part(stage, *names)(m))


SFM_PARTS = ("extract", "match", "map", "georegister")
POISSON_PARTS = ("solve", "cleanup", "decimate")
REPORT_TEXTURE, REPORT_MESH_PARTS = ("texture",), ("3d views", "decimate", "glb")


def _stage(name: str) -> Callable[[dict[str, Any]], float]:
    return lambda m: float(m["wall_s"][name])


# A per-image (per-pair) term next to the per-pixel (per-keypoint) one where a small job's time is mostly
# per-item overhead (files, Python, verification): a pixel term alone then carries that overhead to 20 MP.
COMPONENTS = [
    Component("frames", "frames", ["raw images x MP"], lambda m: [m["raw_images"] * m["megapixels"]],
              _stage("frames"), "node"),
    Component("sfm.extract", "sfm", ["images", "images x SIFT MP"],
              lambda m: [m["images"], m["images"] * m["sift_megapixels"]], _part("sfm", "extract"), "node", "sift"),
    Component("sfm.match", "sfm", ["pairs", "pairs x (kp/1000)^2"],
              lambda m: [m["pairs"], m["pairs"] * (m["keypoints_mean"] / 1e3) ** 2], _part("sfm", "match"), "node",
              "sift"),
    Component("sfm.map", "sfm", ["observations x N^0.3"],
              lambda m: [m["observations"] * m["registered"] ** MAP_EXTRA_EXPONENT], _part("sfm", "map"), "bands"),
    Component("sfm.georegister", "sfm", ["images"], lambda m: [m["images"]], _part("sfm", "georegister"), "serial"),
    Component("sfm.rest", "sfm", ["images"], lambda m: [m["images"]], _rest("sfm", *SFM_PARTS), "serial"),
    Component("dense", "dense", ["images", "G pixel-planes"], lambda m: [m["images"], m["plane_pixels_g"]],
              _stage("dense"), "cluster", "cnn"),
    Component("mesh.solve", "mesh", ["M fused points", "M raw triangles"],
              lambda m: [m["fused_points"] / 1e6, m["raw_triangles"] / 1e6], _part("mesh", "solve"), "serial",
              probes=lambda m: [([p["points"] / 1e6, p["raw_triangles"] / 1e6], p["solve_s"])
                                for p in m["poisson_probes"]]),
    Component("mesh.cleanup", "mesh", ["M raw triangles"], lambda m: [m["raw_triangles"] / 1e6],
              _part("mesh", "cleanup"), "serial"),
    Component("mesh.decimate", "mesh", ["M triangles decimated"], lambda m: [m["decimated_from"] / 1e6],
              _part("mesh", "decimate"), "serial"),
    Component("mesh.rest", "mesh", ["M fused points", "M triangles"],
              lambda m: [m["fused_points"] / 1e6, m["mesh_triangles"] / 1e6], _rest("mesh", *POISSON_PARTS), "serial"),
    Component("segmentation", "segmentation", ["images", "images x MP"],
              lambda m: [m["images"], m["images"] * m["megapixels"]], _stage("segmentation"), "cluster", "cnn"),
    Component("projection", "projection", ["images"], lambda m: [m["images"]], _stage("projection"), "serial"),
    Component("report.texture", "report", ["images x MP", "M texels"],
              lambda m: [m["images"] * m["megapixels"], m["texels"] / 1e6], _part("report", *REPORT_TEXTURE),
              "serial", probes=lambda m: [([p["images"] * m["megapixels"], p["texels"] / 1e6], p["texture_s"])
                                          for p in m["texture_probes"]]),
    Component("report.mesh", "report", ["M mesh triangles"], lambda m: [m["report_mesh_triangles"] / 1e6],
              _part("report", *REPORT_MESH_PARTS), "serial"),
    Component("report.rest", "report", ["images"], lambda m: [m["images"]],
              _rest("report", *REPORT_TEXTURE, *REPORT_MESH_PARTS), "serial"),
]


def fit_costs(rows: list[list[float]], times: list[float]) -> tuple[float, list[float]]:
    """Non-negative least squares ``t = a + sum(b_i x_i)``: no cost starts below zero or falls with size.
    Columns are scaled to unit norm first so that NNLS treats small and large regressors alike."""
    design = np.column_stack([np.ones(len(rows)), np.asarray(rows, float)])
    norms = np.linalg.norm(design, axis=0)
    norms[norms == 0] = 1.0
    coefficients, _ = nnls(design / norms, np.asarray(times, float))
    coefficients = coefficients / norms
    return float(coefficients[0]), [float(c) for c in coefficients[1:]]


def fit_model(train: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per component: intercept a (s), slopes b (s per unit of each regressor), and the fit's worst residual."""
    fits = {}
    for comp in COMPONENTS:
        rows, times = [comp.regressors(m) for m in train], [comp.time_s(m) for m in train]
        for extra_rows, extra_time in (row for m in train for row in (comp.probes(m) if comp.probes else [])):
            rows.append(extra_rows)
            times.append(extra_time)
        a, b = fit_costs(rows, times)
        residuals = [t - a - float(np.dot(b, r)) for r, t in zip(rows, times, strict=True)]
        fits[comp.name] = {"a_s": a, "b_s": b, "max_abs_residual_s": float(np.max(np.abs(residuals)))}
    return fits


def component_time(fit: dict[str, Any], comp: Component, features: dict[str, Any]) -> tuple[float, float]:
    """The fixed and the growing seconds of ``comp`` for a job described by ``features``."""
    return fit["a_s"], float(np.dot(fit["b_s"], comp.regressors(features)))


def predict_components(fits: dict[str, dict[str, Any]], features: dict[str, Any]) -> dict[str, float]:
    """Seconds per component on this machine (2 cores) for a job described by ``features``."""
    return {c.name: sum(component_time(fits[c.name], c, features)) for c in COMPONENTS}


def by_stage(per_component: dict[str, float]) -> dict[str, float]:
    totals = dict.fromkeys(STAGES, 0.0)
    for comp in COMPONENTS:
        totals[comp.stage] += per_component[comp.name]
    return totals


def stage_parallelism(measured: list[dict[str, Any]]) -> dict[str, float]:
    """CPU over wall seconds per stage in the least contended size (the highest ratio, at most the 2 cores)."""
    return {stage: min(2.0, max(1.0, max(m["cpu_s"][stage] / m["wall_s"][stage] for m in measured
                                         if m["wall_s"][stage] > 0))) for stage in STAGES}


def cpu_equivalent(measured: dict[str, Any], parallelism: dict[str, float]) -> dict[str, Any]:
    """``measured`` with its wall seconds replaced by CPU seconds / the stage's parallelism: the wall time of an
    uncontended run. On a shared machine a waiting process gathers wall time but no CPU time, so a fit to
    these is not thrown by the other users' load; a stage's sub-steps and the Poisson probes share its CPU by
    their wall."""
    wall = {stage: measured["cpu_s"][stage] / parallelism[stage] for stage in STAGES}
    factors = {stage: wall[stage] / measured["wall_s"][stage] if measured["wall_s"][stage] > 0 else 1.0
               for stage in STAGES}
    sub_timings = {stage: {k: v * factors[stage] for k, v in timings.items()}
                   for stage, timings in measured["sub_timings_s"].items()}
    probes = [{**p, "solve_s": p["solve_s"] * factors["mesh"]} for p in measured["poisson_probes"]]
    textures = [{**p, "texture_s": p["texture_s"] * factors["report"]} for p in measured["texture_probes"]]
    return {**measured, "wall_s": wall, "sub_timings_s": sub_timings, "poisson_probes": probes,
            "texture_probes": textures}


def check_size(fits: dict[str, dict[str, Any]], measured: dict[str, Any]) -> dict[str, Any]:
    """Predicted vs measured wall seconds per stage and in total for a size the fit did not see."""
    predicted = by_stage(predict_components(fits, measured))
    rows = {}
    for stage in STAGES:
        got = measured["wall_s"][stage]
        error = (predicted[stage] - got) / got if got > 0 else 0.0
        rows[stage] = {"predicted_s": predicted[stage], "measured_s": got, "error": error,
                       "pass": abs(error) <= 0.20}
    total_p, total_m = sum(predicted.values()), sum(measured["wall_s"][s] for s in STAGES)
    rows["total"] = {"predicted_s": total_p, "measured_s": total_m, "error": (total_p - total_m) / total_m,
                     "pass": abs(total_p - total_m) <= 0.20 * total_m}
    return rows


# --------------------------------------------------------------------------------------------------------------
# The tower
# --------------------------------------------------------------------------------------------------------------

def tower_features(measured: list[dict[str, Any]]) -> dict[str, Any]:
    """The 130-m tower's regressors: the plan's counts and the camera, and ratios measured here carried over."""
    from flightplan.planner import make_plan
    from flightplan.spec import InspectionSpec
    from reconstruction.chunks import plan_chunks
    from reconstruction.dense_stage import POISSON_CELL_SPACINGS, MeshOptions
    from reconstruction.mesh.poisson import OCTREE_SCALE, octree_depth
    from reports.stage import ReportOptions

    plan = make_plan(InspectionSpec.model_validate(TOWER_SPEC))
    camera = InspectionSpec.model_validate(TOWER_SPEC).camera
    width, height = camera.width_px, camera.height_px
    largest_mp = max(measured, key=lambda m: m["megapixels"])
    largest_n = max(measured, key=lambda m: m["images"])
    sift_mp = sift_megapixels(width, height)
    # Keypoints grow with the pixels SIFT sees until max_num_features; carried from the largest images here.
    keypoints = min(SIFT_MAX_FEATURES, largest_mp["keypoints_mean"] / largest_mp["sift_megapixels"] * sift_mp)
    # Spatial matching: pairs per image settle once the border images are few; the most images measured.
    pairs_per_image = largest_n["pairs"] / largest_n["images"]
    observations_per_keypoint = float(np.mean([m["observations"] / (m["registered"] * m["keypoints_mean"])
                                               for m in measured]))
    stops = [wp for wp in plan.waypoints if wp.shots > 0]
    bands = plan_chunks({str(i): wp.z for i, wp in enumerate(stops)}, TOWER_CHUNK_HEIGHT_M, TOWER_CHUNK_OVERLAP_M)
    band_sizes = [len(band) for band in bands]
    # Dense: the sweep's planes grow with the sweep level's width (disparity in px), capped at max_planes.
    depth_w, depth_h = round(width * DENSE_DOWNSCALE), round(height * DENSE_DOWNSCALE)
    per_width = float(np.mean([m["planes_mean"] / m["sweep_width_px"] for m in measured]))
    planes = min(MAX_PLANES, per_width * depth_w / 2)
    plane_pixels = plan.derived.stops * (planes * (depth_w / 2) * (depth_h / 2) + REFINE_PLANES * depth_w * depth_h)
    # Fused points: density per point spacing squared, measured, over the tower's surface.
    density = float(np.mean([m["fused_points"] * m["point_spacing_m"] ** 2 / m["mesh_area_m2"] for m in measured]))
    spacing_m = plan.derived.gsd_mm / 1000.0 / DENSE_DOWNSCALE
    area_m2 = 2 * math.pi * TOWER_SPEC["structure"]["base_radius_m"] * TOWER_SPEC["structure"]["height_m"]
    # Poisson: the depth auto_depth gives (a cell of 3 point spacings, at most depth 11) over the tower's 130-m
    # cube; raw triangles per cell^2 of imaged surface as measured, the clean-up's share of them as measured, and
    # the decimation past max_triangles.
    max_triangles = MeshOptions().max_triangles
    extent_m = TOWER_SPEC["structure"]["height_m"] * OCTREE_SCALE
    depth = octree_depth(extent_m, POISSON_CELL_SPACINGS * spacing_m)
    cell_m = extent_m / 2**depth
    raw_per_cell = float(np.mean([m["raw_triangles"] * m["poisson_cell_m"] ** 2 / m["mesh_area_m2"] for m in measured]))
    cleaned_share = float(np.mean([m["cleaned_triangles"] / m["raw_triangles"] for m in measured]))
    raw_triangles = raw_per_cell * area_m2 / cell_m**2
    cleaned = cleaned_share * raw_triangles
    triangles = min(cleaned, max_triangles)
    # The report's atlas: one texel per GSD over the surface, at most texture_max_px a side.
    atlas_side = ReportOptions().texture_max_px
    texels = min(atlas_side**2, area_m2 / (plan.derived.gsd_mm / 1000.0) ** 2)
    return {
        "raw_images": plan.derived.images, "images": plan.derived.stops, "registered": plan.derived.stops,
        "width_px": width, "height_px": height, "megapixels": width * height / 1e6, "sift_megapixels": sift_mp,
        "keypoints_mean": keypoints, "pairs": pairs_per_image * plan.derived.stops,
        "pairs_per_image": pairs_per_image,
        "observations": observations_per_keypoint * keypoints * plan.derived.stops,
        "observations_per_keypoint": observations_per_keypoint,
        "bands": band_sizes, "planes": planes, "plane_pixels_g": plane_pixels / 1e9,
        "fused_points": density * area_m2 / spacing_m**2, "surface_m2": area_m2, "point_spacing_m": spacing_m,
        # Open3D holds a cloud's points, normals and colours as float64: 72 bytes a point, in one process.
        "fused_cloud_gib": density * area_m2 / spacing_m**2 * 72 / 2**30,
        "poisson_depth": depth, "poisson_cell_m": cell_m, "raw_triangles": raw_triangles,
        "cleaned_triangles": cleaned, "decimated_from": cleaned if cleaned > max_triangles else 0.0,
        "mesh_triangles": triangles, "report_mesh_triangles": triangles, "texels": texels,
        "gsd_mm": plan.derived.gsd_mm, "columns": plan.derived.columns, "rows": plan.derived.rows,
    }


def tower_components(fits: dict[str, dict[str, Any]], tower: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per component on this machine: the fixed part, the growing part, and for the map the bands."""
    out: dict[str, dict[str, Any]] = {}
    for comp in COMPONENTS:
        fit = fits[comp.name]
        if comp.name == "sfm.map":
            a, (b,) = fit["a_s"], fit["b_s"]
            obs_per_image = tower["observations"] / tower["images"]
            band_s = [a + b * obs_per_image * n * n**MAP_EXTRA_EXPONENT for n in tower["bands"]]
            single = a + b * tower["observations"] * tower["images"] ** MAP_EXTRA_EXPONENT
            out[comp.name] = {"fixed_s": 0.0, "growing_s": sum(band_s), "band_s": band_s, "single_run_s": single}
            out["sfm.merge"] = {"fixed_s": 0.0, "growing_s": MERGE_TO_MAP * single}
            continue
        fixed, growing = component_time(fit, comp, tower)
        out[comp.name] = {"fixed_s": fixed, "growing_s": growing}
    return out


def scenarios(parts: dict[str, dict[str, Any]], efficiency: float, gpu_speedup: float,
              sift_speedup: float, machines: int = 8, cores: int = 16) -> dict[str, dict[str, float]]:
    """Wall seconds per stage on 1 x 2 cores (as measured), ``machines`` x ``cores`` and the same with one GPU
    each. Only the growing part of a cost is divided; its fixed part runs once, as measured."""
    node = cores / 2 * efficiency
    cluster = machines * node
    band_slots = machines * cores // 2  # a band maps with 2 COLMAP threads, as measured here
    result: dict[str, dict[str, float]] = {"1 x 2 cores": {}, f"{machines} x {cores} cores": {},
                                           f"{machines} x {cores} cores + 1 GPU each": {}}
    stage_of = {c.name: c for c in COMPONENTS}
    for name, part in parts.items():
        comp = stage_of.get(name)
        stage = comp.stage if comp else "sfm"
        single = part["fixed_s"] + part["growing_s"]
        if name == "sfm.map":
            rounds = math.ceil(len(part["band_s"]) / band_slots)
            multi = rounds * max(part["band_s"])
        elif comp is None or comp.scaling == "serial":
            multi = single
        else:
            multi = part["fixed_s"] + part["growing_s"] / (cluster if comp.scaling == "cluster" else node)
        gpu = multi
        if comp is not None and comp.gpu == "cnn":  # one GPU per machine, tasks fanned out over the machines
            gpu = part["fixed_s"] + part["growing_s"] / (machines * gpu_speedup)
        elif comp is not None and comp.gpu == "sift":  # in the sfm stage task: one node, one GPU
            gpu = part["fixed_s"] + part["growing_s"] / sift_speedup
        for key, value in zip(result, (single, multi, gpu), strict=True):
            result[key][stage] = result[key].get(stage, 0.0) + value
    return result


# --------------------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------------------

def hours(seconds: float) -> str:
    if seconds >= 86400 * 2:
        return f"{seconds / 86400:.1f} d"
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    if seconds >= 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds:.1f} s"


def print_report(report: dict[str, Any]) -> None:
    measured = report["measured"]
    print("\n## Measured (wall s / CPU s per stage; per image and per MP: wall)")
    print("| size | images (raw) | px | " + " | ".join(STAGES) + " | total | load before / after |")
    print("|---|---|---|" + "---|" * (len(STAGES) + 2))
    for m in measured:
        cells = [f"{m['wall_s'][s]:.1f} / {m['cpu_s'][s]:.1f}" for s in STAGES]
        total = sum(m["wall_s"].values())
        print(f"| {m['size']}{' (check)' if m.get('check') else ''} | {m['images']} ({m['raw_images']}) | "
              f"{m['width_px']}x{m['height_px']} | " + " | ".join(cells) + f" | {total:.1f} | "
              f"{m['load_before'][0]:.2f} / {m['load_after'][0]:.2f} |")
    for m in measured:
        per_image = ", ".join(f"{s} {m['wall_s'][s] / m['images']:.2f}" for s in STAGES)
        per_mp = ", ".join(f"{s} {m['wall_s'][s] / (m['images'] * m['megapixels']):.2f}" for s in STAGES)
        cpu_per_image = ", ".join(f"{s} {m['cpu_s'][s] / m['images']:.2f}" for s in STAGES)
        print(f"{m['size']}: wall s/image: {per_image}\n  wall s/(image MP): {per_mp}\n  CPU s/image: {cpu_per_image}")
        speeds = ", ".join(f"{s} {m['speed_s'][s] * 1e3:.0f}" for s in STAGES)
        probes = ", ".join(f"depth {p['depth']}: {p['points']:,} points, {p['raw_triangles']:,} triangles, "
                           f"{p['solve_s']:.1f} s" for p in m["poisson_probes"])
        textures = ", ".join(f"{p['images']} images: {p['texture_s']:.1f} s" for p in m["texture_probes"])
        print(f"  speed probe ms: {speeds}\n  Poisson probes: {probes}\n  texture probes ({m['texels']:,} texels): "
              f"{textures}")
    for target, analysis in report["analyses"].items():
        print(f"\n# Model on {TARGET_TITLES[target]}")
        print_analysis(report, analysis)
    print("\nAssumptions:")
    for line in report["assumptions"]:
        print(f"- {line}")


TARGET_TITLES = {"wall": "wall seconds as measured",
                 "cpu": "CPU seconds / the stage's parallelism (uncontended wall; robust to other users' load)"}


def print_analysis(report: dict[str, Any], analysis: dict[str, Any]) -> None:
    print("\n## Fit: t = a + b x (training sizes " + ", ".join(report["train_sizes"]) + ")")
    print("| component | a (s) | b (s per unit of x) | worst residual (s) |")
    print("|---|---|---|---|")
    for comp in COMPONENTS:
        fit = analysis["fits"][comp.name]
        slopes = " + ".join(f"{b:.4g} x {x}" for b, x in zip(fit["b_s"], comp.grows_with, strict=True))
        print(f"| {comp.name} | {fit['a_s']:.2f} | {slopes} | {fit['max_abs_residual_s']:.2f} |")
    if analysis.get("check"):
        print(f"\n## Check against {report['check_size']} (not fitted); pass: within 20 %")
        print("| stage | predicted s | measured s | error | pass |")
        print("|---|---|---|---|---|")
        for stage, row in analysis["check"].items():
            print(f"| {stage} | {row['predicted_s']:.1f} | {row['measured_s']:.1f} | {row['error']:+.0%} | "
                  f"{'yes' if row['pass'] else 'NO'} |")
    tower = analysis["tower"]
    print(f"\n## The 130-m tower: {tower['raw_images']:,} images of {tower['megapixels']:.1f} MP "
          f"({tower['images']:,} selected frames into SfM; {len(tower['bands'])} SfM bands of "
          f"{min(tower['bands'])}-{max(tower['bands'])} images)")
    print(f"(fused cloud {tower['fused_points']:.3g} points at {tower['point_spacing_m'] * 1e3:.2f} mm: "
          f"{tower['fused_cloud_gib']:,.0f} GiB in the one dense/mesh process; Poisson depth {tower['poisson_depth']}, "
          f"{tower['poisson_cell_m'] * 100:.1f}-cm cells, {tower['raw_triangles']:.3g} raw triangles; keypoints "
          f"{tower['keypoints_mean']:,.0f} per image, {tower['pairs_per_image']:.1f} pairs per image, "
          f"{tower['planes']:.0f} sweep planes)")
    names = list(analysis["predictions"])
    print("| stage | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for stage in STAGES:
        print(f"| {stage} | " + " | ".join(hours(analysis["predictions"][n][stage]) for n in names) + " |")
    print("| **total** | " + " | ".join(f"**{hours(sum(analysis['predictions'][n].values()))}**" for n in names) + " |")
    print("| dominant | " + " | ".join(analysis["dominant"][n] for n in names) + " |")


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_size(work: Path, size: Size, reuse: bool) -> dict[str, Any]:
    """Measure ``size`` in a fresh process (cold caches, its own memory); ``reuse``: take an earlier result."""
    root = work / size.label.replace("@", "_s")
    done = root / "measure.json"
    if reuse and done.exists():
        return json.loads(done.read_text())
    if root.exists():
        import shutil

        shutil.rmtree(root)
    print(f"cost model: measuring {size.label} in {root} (load {os.getloadavg()[0]:.2f})", flush=True)
    subprocess.run([sys.executable, __file__, "--worker", str(root), "--size", size.label], check=True)
    return json.loads(done.read_text())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-w", "--work", type=Path, default=Path("/tmp/towerscan-cost-model"))
    # Three image scales, so that a per-image cost and a per-pixel one come apart; 72@0.4 is the one whose Poisson
    # mesh went past max_triangles (2026-12-22), so the decimation is in the fit. The check size is new to it.
    parser.add_argument("--sizes", default="24@0.3,48@0.5,96@0.3,24@0.5,72@0.4",
                        help="training sizes, STOPS@SCALE,...")
    parser.add_argument("--check", default="60@0.45", help="the size that checks the fit ('' for none)")
    parser.add_argument("--reuse", action="store_true", help="reuse sizes measured before in WORK")
    parser.add_argument("--efficiency", type=float, default=0.7,
                        help="parallel efficiency of image-parallel work beyond the 2 cores measured")
    parser.add_argument("--gpu-speedup", type=float, default=30.0,
                        help="assumed: one GPU against this 2-core CPU on the torch sweep and the CNN")
    parser.add_argument("--gpu-sift-speedup", type=float, default=10.0,
                        help="assumed: pycolmap-cuda12 SIFT extraction and matching against this 2-core CPU")
    parser.add_argument("--json", type=Path, help="write everything here")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--size", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        import logging

        logging.basicConfig(level=logging.WARNING)
        measure_size(args.worker, Size.parse(args.size))
        return 0

    begin = time.perf_counter()
    load_start = os.getloadavg()
    train_sizes = [Size.parse(s) for s in args.sizes.split(",") if s]
    check = Size.parse(args.check) if args.check else None
    train = [run_size(args.work, s, args.reuse) for s in train_sizes]
    checked = run_size(args.work, check, args.reuse) if check else None
    parallelism = stage_parallelism(train + ([checked] if checked else []))
    targets = {"wall": (train, checked),
               "cpu": ([cpu_equivalent(m, parallelism) for m in train],
                       cpu_equivalent(checked, parallelism) if checked else None)}
    analyses = {}
    for target, (fit_on, check_on) in targets.items():
        fits = fit_model(fit_on)
        tower = tower_features(fit_on)
        parts = tower_components(fits, tower)
        predictions = scenarios(parts, args.efficiency, args.gpu_speedup, args.gpu_sift_speedup)
        analyses[target] = {
            "fits": fits, "check": check_size(fits, check_on) if check_on else None, "tower": tower,
            "tower_components_s": parts, "predictions": predictions,
            "dominant": {name: max(stages, key=stages.get) for name, stages in predictions.items()}}
    report: dict[str, Any] = {
        "date": date.today().isoformat(), "commit": git_commit(),
        "machine": f"{platform.node()}: {os.cpu_count()} cores, {platform.processor() or platform.machine()}",
        "train_sizes": [s.label for s in train_sizes], "check_size": check.label if check else None,
        "measured": train + ([{**checked, "check": True}] if checked else []),
        "fit_meaning": {c.name: c.grows_with for c in COMPONENTS},
        "stage_parallelism": parallelism, "analyses": analyses,
        "assumptions": [
            f"parallel efficiency {args.efficiency:.0%} for image-parallel work beyond the 2 cores measured: "
            "dense and segmentation fan out over all nodes (Ray tasks per image), frames and SfM extraction and "
            "matching use the cores of the one node their stage task runs on (docs/scale-out.md)",
            "SfM map: bands of 10 m sharing 0.6 m (plan_chunks), each on 2 COLMAP threads as measured here, all "
            "at once when the cluster has a 2-core slot per band (memory ~5-9 GiB per band allowing); no gain "
            "from more threads per band; the merge is serial, at "
            f"{MERGE_TO_MAP:.2f} x the single-run map model (bench_chunked_sfm's ratio at 159 images)",
            f"mapping grows as observations x N^{MAP_EXTRA_EXPONENT} (N^1.3 per bench_chunked_sfm, 1.22-1.42)",
            "mesh, projection, report, georegistration: one process, no faster on more cores",
            f"GPU: not measured in this session; assumed {args.gpu_speedup:g}x this 2-core CPU for the torch "
            f"sweep and the CNN (1 GPU per machine, tasks over 8 machines) and {args.gpu_sift_speedup:g}x for "
            "pycolmap-cuda12 SIFT and matching (one node's GPU: the sfm stage task); FINDINGS.md has no GPU figure",
            "keypoints per image carried from the largest images here to the 2000-px SIFT size (capped at 8192); "
            "fused-point density per spacing^2 and pairs per image as measured",
            "the tower is hundreds to thousands of times the images measured, at many times their pixels: "
            "its figures are orders of magnitude, not a schedule",
        ],
        "load": {"start": load_start, "end": os.getloadavg()},
        "run_s": time.perf_counter() - begin,
    }
    print_report(report)
    print(f"\ncost model: {hours(report['run_s'])} on {report['machine']}; load 1-min average "
          f"{load_start[0]:.2f} at the start, {report['load']['end'][0]:.2f} at the end; commit {report['commit']}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
