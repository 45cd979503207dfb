"""Benchmark: the same crack point placed from every camera that sees it (issue 7: <= 0.5 mm at 0.1 mm GSD).

usage: python tests/benchmarks/bench_point_spread.py WORKSPACE [WORKSPACE...] [-o OUT.json]
Each WORKSPACE is a finished simulated job (``towerscan demo`` or ``bench_demo.py -w``):
``data/truth`` (the simulator's cameras and structure), ``sfm/model`` and ``mesh/``.

Points every 5 mm along each true crack are found in each image through the simulator's
camera (where the crack really is in that image, visible on the true structure), then cast
through the reconstructed camera onto the reconstructed mesh, as the projection stage
places a skeleton point. This measures the geometry (cameras, distortion, mesh), not the
segmentation. Reported per workspace: the mean distance between the placements of one
point from two cameras (all pairs), and the mean distance from the true point, in mm and
in GSD. The seed's figure (seed 002: 0.86 mm, at 0.1 mm GSD) is 8.6 GSD; the issue's
target, 0.5 mm at 0.1 mm GSD, is 5 GSD. Our simulated missions fly at 0.48-1.1 mm GSD, so
the comparison is made in GSD, where a reconstruction limited by its reprojection error
scales with the pixel.
"""

from __future__ import annotations

import argparse
import json
from itertools import combinations
from pathlib import Path

import numpy as np

from core.atomic import write_json_atomic
from projection.evaluate import crack_polylines
from projection.stage import load_mesh, load_views, mesh_file

SPACING_M = 0.005
TARGET_GSD = 5.0
"""Issue 7: 0.5 mm at 0.1 mm GSD."""


def spread(workspace: Path) -> dict:
    """Pairwise and absolute placement errors of true crack points for one workspace."""
    truth = json.loads((workspace / "data" / "ground_truth.json").read_text())
    true_views = load_views(workspace / "data" / "truth")
    views = load_views(workspace / "sfm" / "model")
    true_caster = load_mesh(workspace / "data" / "truth" / "structure.ply")
    caster = load_mesh(mesh_file(workspace / "mesh"))
    points = np.concatenate([line.resampled(SPACING_M).points for crack in truth["cracks"]
                             for line in crack_polylines(crack)])
    placed: list[list[np.ndarray]] = [[] for _ in points]
    for name, view in views.items():
        true_view = true_views.get(name)
        if true_view is None:
            continue
        xy, inside = true_view.in_frame(points)
        inside[inside] = true_caster.visible_from(true_view, points[inside])
        if not inside.any():
            continue
        hits = caster.cast_pixels(view, xy[inside])
        for k, ok, point in zip(np.flatnonzero(inside), hits.ok, hits.points, strict=True):
            if ok:
                placed[k].append(point)
    pairwise = [float(np.linalg.norm(a - b)) for spots in placed for a, b in combinations(spots, 2)]
    absolute = [float(np.linalg.norm(spot - points[k])) for k, spots in enumerate(placed) for spot in spots]
    gsd_mm = float(truth["gsd_mm"])
    return {"workspace": str(workspace), "gsd_mm": gsd_mm, "points": len(points),
            "points_seen_twice": sum(len(s) >= 2 for s in placed), "pairs": len(pairwise),
            "pairwise_mm_mean": round(1000 * float(np.mean(pairwise)), 3) if pairwise else None,
            "pairwise_mm_p95": round(1000 * float(np.percentile(pairwise, 95)), 3) if pairwise else None,
            "pairwise_gsd_mean": round(1000 * float(np.mean(pairwise)) / gsd_mm, 3) if pairwise else None,
            "absolute_mm_mean": round(1000 * float(np.mean(absolute)), 3) if absolute else None,
            "target_gsd": TARGET_GSD}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workspaces", nargs="+", type=Path)
    parser.add_argument("-o", "--out", type=Path, default=Path("bench_point_spread.json"))
    args = parser.parse_args(argv)
    rows = [spread(workspace) for workspace in args.workspaces]
    columns = ("gsd_mm", "pairs", "pairwise_mm_mean", "pairwise_gsd_mean", "pairwise_mm_p95", "absolute_mm_mean")
    print(f"{'workspace':24s}" + "".join(f"{name:>18s}" for name in columns))
    for row in rows:
        print(f"{Path(row['workspace']).name:24s}" + "".join(f"{row[name]!s:>18s}" for name in columns))
    write_json_atomic(args.out, {"target_gsd": TARGET_GSD, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
