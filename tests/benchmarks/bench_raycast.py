"""Benchmark: projection.raycast against raw Embree on a 201k-triangle cylinder (issue 7 goal: >= 50 %).

usage: python tests/benchmarks/bench_raycast.py [OUT.json] [--rounds N]   (default: bench_raycast.json in cwd)

The mesh is the FINDINGS.md one (open3d cylinder, r = 2.5 m, 500 x 200 quads = 201k
triangles), seen at 1 m standoff by a 2000 x 1000 px camera, so all 2 M pixels hit it.
Rows:
- raw open3d ``RaycastingScene.cast_rays`` on prepared float32 rays (the reference),
- raw trimesh + embreex ``intersects_first`` on the same rays (the other backend),
- ``MeshCaster.cast`` from prepared float64 directions (hits, normals, float64 refinement, flags),
- ``MeshCaster.cast_pixels`` from pixels, PINHOLE, SIMPLE_RADIAL and OPENCV with tangential terms
  (adds the undistortion: raycast.Undistortion, COLMAP's Newton iteration vectorised),
- the undistortion alone: ``PosedCamera.ray_directions`` SIMPLE_RADIAL (vectorised, with the
  directions) against pycolmap's per-point ``cam_from_img``, which cast_pixels used before.
Methods run interleaved, best of N rounds each, because the machine is shared. The JSON also
says whether both cast_pixels rows reach the goal.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pycolmap
import trimesh

from projection import raycast
from projection.raycast import MeshCaster, PosedCamera, Undistortion

WIDTH, HEIGHT = 2000, 1000
GOAL = 0.5
"""Issue 7: cast_pixels at >= 50 % of raw cast_rays' throughput."""


def cylinder() -> tuple[np.ndarray, np.ndarray]:
    """The 201k-triangle cylinder of FINDINGS.md (axis z, centred on the origin)."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=2.5, height=10.0, resolution=500, split=200)
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def view(model: str) -> PosedCamera:
    """A camera 1 m off the surface at azimuth 0 (on +y), looking at the axis; x right = -x world, y down = -z."""
    params = {"PINHOLE": [1400.0, 1400.0, WIDTH / 2, HEIGHT / 2],
              "SIMPLE_RADIAL": [1400.0, WIDTH / 2, HEIGHT / 2, -0.08],
              "OPENCV": [1400.0, 1410.0, WIDTH / 2, HEIGHT / 2, -0.08, 0.01, 1e-3, -5e-4]}
    camera = pycolmap.Camera(model=model, width=WIDTH, height=HEIGHT, params=params[model])
    rotation = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
    centre = np.array([0.0, 3.5, 0.0])
    return PosedCamera(camera, np.column_stack([rotation, -rotation @ centre]))


def pixel_grid() -> np.ndarray:
    """Every pixel centre (COLMAP convention), (W H, 2)."""
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    return np.column_stack([u.ravel(), v.ravel()])


def interleaved_best(functions: dict[str, object], rounds: int) -> dict[str, float]:
    """Smallest wall time of each function over ``rounds`` rounds, one call of each per round (after a warm-up)."""
    best = {name: float("inf") for name in functions}
    for function in functions.values():
        function()
    for _ in range(rounds):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="bench_raycast.json")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)

    vertices, faces = cylinder()
    caster = MeshCaster(vertices, faces)
    pinhole, radial, opencv = view("PINHOLE"), view("SIMPLE_RADIAL"), view("OPENCV")
    xy = pixel_grid()
    directions = radial.ray_directions(xy)
    rays = np.empty((len(xy), 6), np.float32)
    rays[:, :3] = radial.centre
    rays[:, 3:] = directions
    raw_scene = o3d.t.geometry.RaycastingScene()
    raw_scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    rays_tensor = o3d.core.Tensor.from_numpy(rays)
    embree = trimesh.Trimesh(vertices, faces, process=False).ray
    origins = np.broadcast_to(radial.centre, directions.shape)

    functions = {
        "raw open3d cast_rays": lambda: raw_scene.cast_rays(rays_tensor),
        "raw trimesh+embreex intersects_first": lambda: embree.intersects_first(origins, directions),
        "MeshCaster.cast (directions)": lambda: caster.cast(radial.centre, directions),
        "MeshCaster.cast_pixels PINHOLE": lambda: caster.cast_pixels(pinhole, xy),
        "MeshCaster.cast_pixels SIMPLE_RADIAL": lambda: caster.cast_pixels(radial, xy),
        "MeshCaster.cast_pixels OPENCV": lambda: caster.cast_pixels(opencv, xy),
        "pycolmap cam_from_img SIMPLE_RADIAL alone": lambda: radial.camera.cam_from_img(xy),
        "PosedCamera.ray_directions SIMPLE_RADIAL": lambda: radial.ray_directions(xy),
    }
    best = interleaved_best(functions, args.rounds)
    raw = best["raw open3d cast_rays"]

    hits = caster.cast_pixels(radial, xy)
    raw_hit = np.isfinite(raw_scene.cast_rays(rays_tensor)["t_hit"].numpy())
    result = {
        "machine": {"cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0]},
        "triangles": len(faces),
        "rays": len(xy),
        "rounds": args.rounds,
        "best_s": {name: round(seconds, 4) for name, seconds in best.items()},
        "mrays_per_s": {name: round(len(xy) / seconds / 1e6, 3) for name, seconds in best.items()},
        "fraction_of_raw": {name: round(raw / seconds, 3) for name, seconds in best.items()},
        "hit_fraction": float((~hits.miss).mean()),
        "grazing_fraction": float(hits.grazing.mean()),
        "hit_masks_identical_to_raw": bool(((~hits.miss) == raw_hit).all()),
        "undistortion_iterations": {name: getattr(Undistortion.of(posed.camera), "iterations", None)
                                    for name, posed in (("SIMPLE_RADIAL", radial), ("OPENCV", opencv))},
        "chunk_rays": raycast.CHUNK_RAYS,
        "block_rays": raycast.BLOCK_RAYS,
        "goal_fraction_of_raw": GOAL,
        "goal_met": all(raw / best[f"MeshCaster.cast_pixels {m}"] >= GOAL for m in ("PINHOLE", "SIMPLE_RADIAL")),
    }
    print(f"ray casting benchmark: {len(xy)} rays, {len(faces)} triangles, {os.cpu_count()} CPUs, "
          f"load {result['machine']['load_avg_1min']:.1f}, best of {args.rounds}")
    print(f"{'method':46s} {'s':>8s} {'Mrays/s':>9s} {'of raw':>7s}")
    for name, seconds in best.items():
        print(f"{name:46s} {seconds:8.3f} {len(xy) / seconds / 1e6:9.2f} {raw / seconds:7.0%}")
    print(f"hits {result['hit_fraction']:.1%}, grazing {result['grazing_fraction']:.1%}, "
          f"hit masks identical to raw: {result['hit_masks_identical_to_raw']}")
    print(f"goal (cast_pixels PINHOLE and SIMPLE_RADIAL >= {GOAL:.0%} of raw): "
          f"{'met' if result['goal_met'] else 'NOT met'}")
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
