"""Benchmark: simulator render time per megapixel on this machine (goal <= 1 s/MP on 2 cores).

usage: python tests/benchmarks/bench_render.py [OUT.json]   (default: bench_render.json in cwd)

Renders full-size (2000 x 1500) views of the tower_section scene with its three cracks.
Crack coverage is analytic (exact box filter of the pixel footprint, simulator.coverage);
the table also shows how far it is from 16 x 16 supersampling, i.e. coverage resolved to
1/16 px. Raw ray casting is timed alone with open3d and with trimesh + embreex on the
same rays, which is why ``simulator.raycast`` uses open3d.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from geometry.chart import chart_for
from geometry.mesh import structure_mesh
from geometry.optics import intrinsics_from_camera, pose_from_attitude
from simulator.coverage import band_coverage
from simulator.cracks import build_crack
from simulator.exif import exif_bytes, with_exif
from simulator.raycast import RayCaster
from simulator.render import Renderer
from simulator.scene import inspected_areas, stain_area
from simulator.sensor import auto_exposure_gain, develop, encode_jpeg, vignetting
from simulator.simulate import DEFAULT_START

SCENE = Path(__file__).resolve().parents[3] / "shared" / "scenes" / "tower_section.yaml"


def best_of(function, repeats: int = 3) -> float:
    """Smallest wall time of ``repeats`` calls (after one warm-up call)."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def coverage_error_vs_supersampling() -> float:
    """Largest |analytic - 16 x 16 supersampled| coverage over random bands (soft edges sampled 16x)."""
    rng = np.random.default_rng(0)
    n = 400
    d, width = rng.uniform(-1.5, 1.5, n), rng.uniform(0.02, 1.5, n)
    softness, g = 0.5 * width, rng.normal(0.0, 1.0, (n, 2))
    s = (np.arange(16) + 0.5) / 16 - 0.5
    x, y = (a.ravel() for a in np.meshgrid(s, s))
    offsets = d[:, None, None] + g[:, 0, None, None] * x[None, :, None] + g[:, 1, None, None] * y[None, :, None]
    brute = (np.abs(offsets + softness[:, None, None] * s[None, None, :]) < width[:, None, None] / 2).mean(axis=(1, 2))
    return float(np.abs(band_coverage(d, width, softness, g) - brute).max())


def main(argv: list[str]) -> int:
    out_path = Path(argv[0]) if argv else Path("bench_render.json")
    spec = load_inspection_spec(SCENE)
    plan = make_plan(spec)
    chart = chart_for(spec.structure)
    cracks = [build_crack(c, chart, spec.surface.seed) for c in spec.cracks]
    renderer = Renderer(spec.structure, spec.surface, cracks, stain_area(inspected_areas(spec, chart), chart))
    intr = intrinsics_from_camera(plan.camera)
    megapixels = intr.width * intr.height / 1e6
    # A stop that sees crack A and the joint: the busiest view of the mission.
    wp = plan.waypoints[14]
    pose = pose_from_attitude(np.array([wp.x, wp.y, wp.z]), wp.heading_deg, wp.gimbal_pitch_deg)

    img, dirs = renderer.surface_image(intr, pose)
    rays = dirs.reshape(3, -1)
    vertices, triangles, _ = structure_mesh(spec.structure)
    caster = RayCaster(vertices, triangles)
    t_o3d = best_of(lambda: caster.cast(pose.centre, rays))
    mesh = trimesh.Trimesh(vertices, triangles, process=False)
    origins = np.broadcast_to(pose.centre, (rays.shape[1], 3))
    t_embree = best_of(lambda: mesh.ray.intersects_first(origins, rays.T))
    hits_o3d = caster.cast(pose.centre, rays)[1] >= 0
    hits_embree = mesh.ray.intersects_first(origins, rays.T) >= 0

    t_surface = best_of(lambda: renderer.surface_image(intr, pose))
    t_albedo = best_of(lambda: renderer.concrete.albedo(img))
    t_cracks = best_of(lambda: renderer.crack_coverage(intr, pose, img))
    t_render = best_of(lambda: renderer.render(intr, pose))
    rendering = renderer.render(intr, pose)
    falloff = vignetting(intr.width, intr.height, intr.cx, intr.cy, 0.2)
    rng = np.random.default_rng(0)

    def camera() -> bytes:
        rgb = develop(rendering.radiance, auto_exposure_gain(rendering.radiance, 0.08, rng), falloff, 0.01, None, rng)
        return with_exif(encode_jpeg(rgb, 92), exif_bytes(32.99, 112.53, 151.0, DEFAULT_START, plan.camera))

    t_camera = best_of(camera)
    rows = [
        ("ray casting, open3d RaycastingScene", t_o3d),
        ("ray casting, trimesh + embreex intersects_first", t_embree),
        ("surface image (cast, snap, coordinates, ray differentials)", t_surface),
        ("concrete albedo", t_albedo),
        ("crack coverage (analytic)", t_cracks),
        ("render total (radiance + coverage)", t_render),
        ("camera (exposure, vignetting, noise, JPEG, EXIF)", t_camera),
        ("image total (render + camera)", t_render + t_camera),
    ]
    result = {
        "machine": {"cpus": os.cpu_count()},
        "image_px": [intr.width, intr.height],
        "triangles": len(triangles),
        "s_per_mp": {name: round(seconds / megapixels, 4) for name, seconds in rows},
        "hit_masks_identical": bool((hits_o3d == hits_embree).all()),
        "coverage_max_error_vs_16x16_supersampling": coverage_error_vs_supersampling(),
        "crack_pixels": rendering.crack_pixels,
    }
    print(f"render benchmark, {intr.width} x {intr.height} px ({megapixels:.1f} MP), {len(triangles)} triangles, "
          f"{os.cpu_count()} CPUs")
    print(f"{'stage':62s} {'s/MP':>8s}")
    for name, seconds in rows:
        print(f"{name:62s} {seconds / megapixels:8.3f}")
    print(f"hit masks identical (open3d vs embreex): {result['hit_masks_identical']}")
    error = result["coverage_max_error_vs_16x16_supersampling"]
    print(f"analytic coverage vs 16x16 supersampling, max error: {error:.4f}")
    out_path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
