"""Benchmark of issue 5 on the simulated demo mission (tower_section.yaml, the demo's 0.5 scale: 1000 x 750 px).

Runs the ``dense`` and ``mesh`` stages' code on the simulator's TRUE cameras (sparse points
triangulated with the poses held fixed, so SfM errors are not part of the figures) and
prints, in the ENU frame against the true surface: the mesh's median and 95th-percentile
absolute distance in GSD (goals 1.5 and 4), completeness within 3 GSD inside the
mission's inspection region and inside the part seen by >= 2 and >= 4 images (goal 95 %),
the primitive fit's radius error (goal 0.5 %), the CPU depth time per megapixel and the
total dense time (goal under 5 minutes on 2 cores). With CUDA, the torch backend runs on
CUDA and on the CPU over the same views in one run.

One shot per stop: the frames stage keeps the sharpest shot of each burst, so the SfM
model of the demo has one image per stop too.

usage: python tests/benchmarks/bench_dense.py [-w WORK] [--scale 0.5] [--downscale 0.5] [--threads 2] [OUT.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace
from pathlib import Path

import open3d as o3d
import pycolmap
import torch

from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from reconstruction.dense.depth import compute_depth_maps
from reconstruction.dense.sparse import triangulate_known_poses
from reconstruction.dense.torch_backend import TorchDepthOptions
from reconstruction.dense.views import plan_views
from reconstruction.dense.workspace import DenseWorkspace
from reconstruction.dense_stage import DenseOptions, MeshOptions, run_dense, run_mesh
from reconstruction.mapping import model_gsd_m
from reconstruction.mesh.compare import round_region, surface_agreement
from simulator.simulate import simulate

SCENE = Path(__file__).resolve().parents[3] / "shared" / "scenes" / "tower_section.yaml"


def _mission(work: Path, scale: float) -> tuple[Path, float]:
    """Simulated images and truth (cached in ``work``) and the images' GSD in metres."""
    spec = load_inspection_spec(SCENE)
    plan = make_plan(spec)
    plan = replace(plan, waypoints=[replace(wp, shots=1) for wp in plan.waypoints])
    data = work / "data"
    if not (data / "truth" / "structure.ply").exists():
        simulate(write_plan(plan, work / "plan.json"), SCENE, data, scale=scale)
    gsd_m = plan.derived.gsd_mm / 1000.0 * spec.camera.to_camera().width_px / round(
        spec.camera.to_camera().width_px * scale)
    return data, gsd_m


def _cuda_against_cpu(workspace: DenseWorkspace, views: int = 6) -> dict[str, float]:
    """Depth time of the torch backend on CUDA and on the CPU over the same views."""
    plans = plan_views(workspace.model())[0][:views]
    times = {}
    for device in ("cuda", "cpu"):
        begin = time.perf_counter()
        maps = compute_depth_maps(workspace, plans, "torch", TorchDepthOptions(device=device))
        times[f"{device}_s_per_megapixel"] = round((time.perf_counter() - begin) / maps.megapixels, 3)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-w", "--work", type=Path, default=Path("/tmp/bench_dense"))
    parser.add_argument("--scale", type=float, default=0.5, help="simulated image scale (demo: 0.5)")
    parser.add_argument("--downscale", type=float, default=DenseOptions().downscale, help="depth-map scale")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("out", nargs="?", type=Path)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    log = logging.getLogger("bench_dense")
    torch.set_num_threads(args.threads)
    spec = load_inspection_spec(SCENE)
    data, gsd = _mission(args.work, args.scale)
    begin = time.perf_counter()
    model = triangulate_known_poses(pycolmap.Reconstruction(data / "truth"), data / "images", args.work / "sparse",
                                    num_threads=args.threads)
    sparse_s = time.perf_counter() - begin
    dense_dir, mesh_dir = args.work / "dense", args.work / "mesh"
    for folder in (dense_dir, mesh_dir):
        folder.mkdir(parents=True, exist_ok=True)
    dense = run_dense(model, data / "images", dense_dir,
                      DenseOptions(downscale=args.downscale, num_threads=args.threads), log, model_gsd_m(model))
    mesh_stats = run_mesh(dense_dir, model, spec.structure, mesh_dir, MeshOptions(num_threads=args.threads), log,
                          model_gsd_m(model))
    mesh = o3d.io.read_triangle_mesh(str(mesh_dir / "mesh.ply"))
    truth = o3d.io.read_triangle_mesh(str(data / "truth" / "structure.ply"))
    region = spec.region
    inspected = surface_agreement(mesh, truth, model, 3 * gsd,
                                  region=lambda p: round_region(p, region.azimuth_deg, region.height_m))
    seen = {k: surface_agreement(mesh, truth, model, 3 * gsd, min_views=k)["completeness"] for k in (2, 4)}
    radius = mesh_stats["fit"]["params"]["base_radius_m"]
    result = {
        "images": dense["images"], "image_size_px": [round(2000 * args.scale), round(1500 * args.scale)],
        "depth_size_px": dense["depth_size_px"], "gsd_mm": round(gsd * 1000, 4), "fused_points": dense["points"],
        "mesh_triangles": mesh_stats["triangles"],
        "mesh_error_gsd": {"median": round(inspected["median_m"] / gsd, 3), "p95": round(inspected["p95_m"] / gsd, 3)},
        "mesh_error_mm": {"median": round(inspected["median_m"] * 1000, 3), "p95": round(inspected["p95_m"] * 1000, 3)},
        "completeness": {"inspection_region": round(inspected["completeness"], 4),
                         "seen_by_2": round(seen[2], 4), "seen_by_4": round(seen[4], 4)},
        "radius_m": radius, "radius_error_pct": round(100 * abs(radius - spec.structure.base_radius_m)
                                                      / spec.structure.base_radius_m, 4),
        "primitive_distance_mm": {k: round(v * 1000, 3) for k, v in mesh_stats["primitive_distance_m"].items()},
        "cpu_depth_s_per_megapixel": dense.get("depth_s_per_megapixel"),
        "dense_s": dense["timings_s"]["total"], "mesh_s": mesh_stats["timings_s"]["total"],
        "total_dense_s": round(dense["timings_s"]["total"] + mesh_stats["timings_s"]["total"], 3),
        "sparse_triangulation_s": round(sparse_s, 3), "threads": args.threads,
        "dense_timings_s": dense["timings_s"], "mesh_timings_s": mesh_stats["timings_s"],
        "messages": dense["messages"] + mesh_stats["messages"]}
    if torch.cuda.is_available():
        result["torch_cuda_vs_cpu"] = _cuda_against_cpu(DenseWorkspace(dense_dir / "workspace"))
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
