"""Benchmark of issue 9: chunked vs single SfM on a simulated tall section.

The mission simulator renders a tall strip of a cylinder (default: 0.3-15 m of a 16 m
tower, 20 degrees wide, the tower section's camera at 0.7 m: 3 columns x ~55 rows, at half
the camera's resolution). Features and matches are computed once by ``run_sfm`` (the single
run, which also maps everything at once); the same database is then mapped again:

- ``chunked``: ``plan_chunks`` + ``map_chunks`` (``--workers`` processes) + ``merge_chunks``,
  what ``run_sfm`` does with ``chunk_height_m`` set;
- ``hierarchical`` (unless ``--no-hierarchical``): ``pycolmap.hierarchical_mapping``, COLMAP's
  own partition of the match graph into clusters of the band size, merged by reprojection;
- ``growth``: the single mapping of the lowest quarter, half, three quarters of the images,
  for the exponent of mapping time against image count (docs/scale-out.md extrapolates it).

Each mapping runs in a fresh process, so its peak memory is its own. Per variant: wall time
per phase, registered images, camera centres against the single run (after a similarity
onto the single run aligned to the truth, mm) and against the truth (after a similarity,
mm), mean reprojection error, points, peak memory. The machine is shared: times carry the
other users' load, the same for every variant only roughly.

usage: python tests/benchmarks/bench_chunked_sfm.py [-w WORK] [--height 15] [--scale 0.5]
       [--chunk-height 3] [--overlap 0.8] [--workers 2] [--no-hierarchical] [OUT.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
import yaml

from flightplan.spec import load_inspection_spec
from geometry.geodesy import wgs84_to_enu
from reconstruction.chunks import map_chunks, merge_chunks, peak_rss_mib, plan_chunks, write_chunk_database
from reconstruction.mapping import CameraPrior, SfmOptions, incremental_options
from reconstruction.sfm import run_sfm
from reconstruction.similarity import umeyama


def scene(height_m: float) -> dict[str, Any]:
    """The tower section's wall, camera and standoff, flown over ``height_m`` of a taller cylinder."""
    return {
        "structure": {"type": "cylinder", "base_radius_m": 1.75, "height_m": height_m + 1.0,
                      "reference": {"lat": 32.99, "lon": 112.53, "alt_m": 150.0}},
        "camera": {"sensor_width_mm": 6.17, "sensor_height_mm": 4.63, "width_px": 2000, "height_px": 1500,
                   "focal_mm": 4.5},
        "mission": {"standoff_m": 0.7, "overlap": 0.6, "vertical_overlap": 0.6, "scheme": "vertical", "burst": 1},
        "region": {"azimuth_deg": [0, 20], "height_m": [0.3, height_m]},
        "surface": {"seed": 7, "albedo": 0.55, "joints": [{"height_m": 1.5, "width_mm": 6.0}], "stains": 4},
        "simulation": {"gps_sigma_m": 0.02},
    }


def simulated(work: Path, height_m: float, scale: float) -> Path:
    """The rendered section (cached in ``work/data`` when its flight log exists)."""
    data = work / "data"
    if (data / "flight_log.csv").exists():
        return data
    # Imported here: every spawned mapping process imports this module, and the renderer costs 1.5 s, 300 MiB.
    from flightplan.plan import write_plan
    from flightplan.planner import make_plan
    from simulator.simulate import simulate

    work.mkdir(parents=True, exist_ok=True)
    path = work / "scene.yaml"
    path.write_text(yaml.safe_dump(scene(height_m), sort_keys=False))
    begin = time.perf_counter()
    simulate(write_plan(make_plan(load_inspection_spec(path)), work / "plan.json"), path, data, scale=scale)
    print(f"simulated in {time.perf_counter() - begin:.0f} s", file=sys.stderr)
    return data


def positions(data: Path, reference: dict[str, float]) -> dict[str, np.ndarray]:
    """ENU positions of the flight log (GPS with the scene's 2 cm noise), as the frames stage reads them."""
    rows = [line.split(",") for line in (data / "flight_log.csv").read_text().splitlines()[1:]]
    return {r[0]: wgs84_to_enu(reference, np.array([float(v) for v in r[2:5]])) for r in rows}


def map_single(job: dict[str, Any]) -> dict[str, Any]:
    """Incremental mapping of ``job['names']`` (all images when None) on the shared database."""
    out = Path(job["out"])
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    pipeline = incremental_options(job["options"], False, False, image_names=job["names"])
    begin = time.perf_counter()
    models = pycolmap.incremental_mapping(job["database"], job["images"], out, options=pipeline)
    seconds = time.perf_counter() - begin
    best = max(models, key=lambda k: models[k].num_reg_images())
    return {"map_s": seconds, "model": str(out / str(best)), "models": len(models), "peak_rss_mib": peak_rss_mib()}


def map_chunked(job: dict[str, Any]) -> dict[str, Any]:
    """What ``run_sfm`` does after matching when ``chunk_height_m`` is set: bands in parallel, then the merge."""
    out = Path(job["out"])
    shutil.rmtree(out, ignore_errors=True)
    options: SfmOptions = job["options"]
    chunks = plan_chunks(job["heights"], options.chunk_height_m, options.chunk_overlap_m)
    begin = time.perf_counter()
    results = map_chunks(job["database"], job["images"], chunks, out, options, False, False)
    map_s = time.perf_counter() - begin
    begin = time.perf_counter()
    merge = merge_chunks(results, job["database"], job["images"], out / "merged", options, False, False)
    merge_s = time.perf_counter() - begin
    return {"map_s": map_s, "merge_s": merge_s, "model": str(out / "merged"), "notes": merge.notes,
            "bands": [{"images": len(r.names), "registered": len(r.registered), "map_s": round(r.seconds, 2),
                       "peak_rss_mib": round(r.peak_rss_mib)} for r in results],
            "merged_bands": len(merge.merged), "alignment_rms_relative": {str(k): a["rms_relative"]
                                                                         for k, a in merge.alignments.items()},
            "peak_rss_mib": peak_rss_mib()}


def band_databases(database: Path, folder: Path, options: SfmOptions, heights: dict[str, float]) -> float:
    """Seconds to write the bands' own databases (part of the chunked map time; measured apart here)."""
    folder.mkdir(parents=True, exist_ok=True)
    begin = time.perf_counter()
    for k, names in enumerate(plan_chunks(heights, options.chunk_height_m, options.chunk_overlap_m)):
        write_chunk_database(database, folder / f"{k}.db", names)
    return time.perf_counter() - begin


def map_hierarchical(job: dict[str, Any]) -> dict[str, Any]:
    """COLMAP's hierarchical mapper with leaf clusters of the band size and the bands' overlap."""
    out = Path(job["out"])
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    options: SfmOptions = job["options"]
    hierarchical = pycolmap.HierarchicalPipelineOptions(num_workers=options.chunk_workers, num_threads=2)
    hierarchical.incremental_options = incremental_options(options, False, False, num_threads=1)
    hierarchical.clustering_options.leaf_max_num_images = job["leaf_images"]
    hierarchical.clustering_options.image_overlap = job["overlap_images"]
    begin = time.perf_counter()
    models = pycolmap.hierarchical_mapping(job["database"], job["images"], out, options=hierarchical)
    seconds = time.perf_counter() - begin
    best = max(models, key=lambda k: models[k].num_reg_images())
    return {"map_s": seconds, "model": str(out / str(best)), "models": len(models), "peak_rss_mib": peak_rss_mib()}


def isolated(function: Any, job: dict[str, Any]) -> dict[str, Any]:
    """``function(job)`` in a fresh process (its own peak memory; the chunk pool nests inside it)."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(function, job).result()


def centres(path: str | Path) -> tuple[dict[str, np.ndarray], pycolmap.Reconstruction]:
    """Registered camera centres of a model on disk."""
    model = pycolmap.Reconstruction(path)
    return {img.name: img.projection_center() for img in model.images.values() if img.has_pose}, model


def aligned_mm(source: dict[str, np.ndarray], target: dict[str, np.ndarray]) -> np.ndarray:
    """Centre distances (mm) after the least-squares similarity of ``source`` onto ``target`` (common names)."""
    names = sorted(source.keys() & target.keys())
    x, y = np.array([source[n] for n in names]), np.array([target[n] for n in names])
    return 1000 * np.linalg.norm(umeyama(x, y).apply(x) - y, axis=1)


def quality(path: str, single_metric: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> dict[str, float]:
    """Registered images, error and the centre differences of one model (single: aligned to the truth first)."""
    own, model = centres(path)
    versus_single, versus_truth = aligned_mm(own, single_metric), aligned_mm(own, truth)
    return {"registered": len(own), "points": model.num_points3D(),
            "mean_reprojection_error_px": float(model.compute_mean_reprojection_error()),
            "vs_single_median_mm": float(np.median(versus_single)), "vs_single_max_mm": float(versus_single.max()),
            "vs_truth_median_mm": float(np.median(versus_truth)), "vs_truth_max_mm": float(versus_truth.max())}


def growth(job: dict[str, Any], names: list[str], heights: dict[str, float], full_s: float) -> list[dict]:
    """Single mapping time of the lowest 1/4, 1/2, 3/4 of the images (by height), and of all of them."""
    ordered = sorted(names, key=lambda n: heights[n])
    rows = []
    for fraction in (0.25, 0.5, 0.75):
        subset = sorted(ordered[:round(fraction * len(ordered))])
        result = isolated(map_single, {**job, "names": subset, "out": job["out"] + f"_{fraction}"})
        rows.append({"images": len(subset), "map_s": result["map_s"]})
    rows.append({"images": len(names), "map_s": full_s})
    counts, seconds = np.log([r["images"] for r in rows]), np.log([r["map_s"] for r in rows])
    exponent = float(np.polyfit(counts, seconds, 1)[0])
    return [*rows, {"exponent": exponent}]


def table(rows: dict[str, dict[str, Any]]) -> str:
    """The summary printed at the end."""
    head = (f"{'variant':<13} {'extract s':>9} {'match s':>7} {'map s':>6} {'merge s':>7} {'reg':>5} "
            f"{'vs single mm (med/max)':>22} {'vs truth mm (med/max)':>21} {'px':>5} {'MiB':>5}")
    lines = [head]
    for name, r in rows.items():
        lines.append(f"{name:<13} {r.get('extract_s', 0):9.1f} {r.get('match_s', 0):7.1f} {r['map_s']:6.1f} "
                     f"{r.get('merge_s', 0):7.1f} {r['registered']:5d} "
                     f"{r['vs_single_median_mm']:10.2f} / {r['vs_single_max_mm']:<9.2f} "
                     f"{r['vs_truth_median_mm']:9.2f} / {r['vs_truth_max_mm']:<9.2f} "
                     f"{r['mean_reprojection_error_px']:5.2f} {r['peak_rss_mib']:5.0f}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="bench_chunked_sfm.json")
    parser.add_argument("-w", "--work", default="bench_chunked_sfm_work")
    parser.add_argument("--height", type=float, default=15.0, help="top of the flown strip, m")
    parser.add_argument("--scale", type=float, default=0.5, help="image size (1 = 2000 x 1500 px)")
    parser.add_argument("--chunk-height", type=float, default=3.0)
    parser.add_argument("--overlap", type=float, default=0.8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-hierarchical", action="store_true")
    args = parser.parse_args(argv)
    work = Path(args.work)
    data = simulated(work, args.height, args.scale)
    spec = load_inspection_spec(work / "scene.yaml")
    where = positions(data, spec.structure.reference.model_dump())
    names = sorted(where)
    heights = {n: float(where[n][2]) for n in names}
    truth_model = pycolmap.Reconstruction(data / "truth")
    camera = truth_model.cameras[next(iter(truth_model.cameras))]
    prior = CameraPrior(camera.width, camera.height, float(camera.params[0]), float(camera.params[1]), True)
    options = SfmOptions(chunk_height_m=args.chunk_height, chunk_overlap_m=args.overlap, chunk_workers=args.workers)

    # The single run: features, matches (once, shared by every variant) and the mapping of all images.
    begin = time.perf_counter()
    single = run_sfm(data / "images", names, dict.fromkeys(names, prior), work / "sfm", where, SfmOptions())
    single_wall = time.perf_counter() - begin
    database = work / "sfm" / "database.db"
    with pycolmap.Database.open(database) as db:
        keypoints = db.num_keypoints() / max(1, db.num_images())
        pairs = db.num_verified_image_pairs()
    job = {"database": str(database), "images": str(data / "images"), "options": options, "heights": heights}
    isolated_single = isolated(map_single, {**job, "names": None, "out": str(work / "single")})
    results = {"single": {**single.timings_s, **isolated_single, "extract_s": single.timings_s["extract"],
                          "match_s": single.timings_s["match"]}}
    results["chunked"] = isolated(map_chunked, {**job, "out": str(work / "chunked")})
    results["chunked"]["band_databases_s"] = band_databases(database, work / "band_db", options, heights)
    if not args.no_hierarchical:
        chunks = plan_chunks(heights, args.chunk_height, args.overlap)
        shared = len(set(chunks[0]) & set(chunks[1])) if len(chunks) > 1 else 0
        results["hierarchical"] = isolated(map_hierarchical, {**job, "out": str(work / "hierarchical"),
                                                              "leaf_images": max(len(c) for c in chunks),
                                                              "overlap_images": shared})

    truth = {img.name: img.projection_center() for img in truth_model.images.values()}
    single_centres, _ = centres(results["single"]["model"])
    names_single = sorted(single_centres)
    x = np.array([single_centres[n] for n in names_single])
    transform = umeyama(x, np.array([truth[n] for n in names_single]))
    single_metric = dict(zip(names_single, transform.apply(x), strict=True))
    for result in results.values():
        result.update(quality(result["model"], single_metric, truth))
    results["growth"] = growth({**job, "out": str(work / "growth")}, names, heights, results["single"]["map_s"])

    report = {"benchmark": "chunked_sfm", "images": len(names), "scale": args.scale,
              "image_size_px": [camera.width, camera.height], "keypoints_per_image": keypoints,
              "verified_pairs": pairs, "matching": single.matching, "single_run_wall_s": single_wall,
              "chunk_height_m": args.chunk_height, "overlap_m": args.overlap, "workers": args.workers, **results}
    print(table({k: v for k, v in results.items() if k != "growth"}))
    growth_rows = results["growth"]
    print("single mapping time vs images: " + ", ".join(f"{r['images']}: {r['map_s']:.1f} s"
                                                         for r in growth_rows[:-1])
          + f"; exponent {growth_rows[-1]['exponent']:.2f}")
    bands = ", ".join(f"{b['registered']}/{b['images']} in {b['map_s']} s ({b['peak_rss_mib']} MiB)"
                      for b in results["chunked"]["bands"])
    print(f"band databases written in {results['chunked']['band_databases_s']:.2f} s; bands: {bands}")
    Path(args.out).write_text(json.dumps(report, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
