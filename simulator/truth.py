"""What the simulator knows: ``ground_truth.json`` (schema towerscan.cracks/1) and the true cameras.

Crack polylines are the rendered paths themselves (1 mm vertices on the surface) in
world ENU; lengths are measured along the 3D polyline; width statistics are weighted by
length (mean = integral of w ds / L; median and p95 of w sampled every 0.1 mm along
the crack). The true cameras are a COLMAP text model (cameras.txt, images.txt and an
empty points3D.txt), readable by ``pycolmap.Reconstruction``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.atomic import write_text_atomic
from geometry.chart import Chart
from geometry.optics import Intrinsics, Pose
from geometry.polylines import arc_length
from simulator.cracks import Crack, CrackPath

CRACKS_SCHEMA = "towerscan.cracks/1"
ORIENTATION_TOLERANCE_DEG = 30.0
"""A crack within this of the vertical (horizontal) direction on the surface is vertical (horizontal)."""


def _orientation(chart: Chart, crack: Crack) -> str:
    """vertical / horizontal / diagonal from the principal direction of the main path on the surface."""
    if crack.branches:
        return "branched"
    path = crack.main
    scale = chart.scale_at(path.c2)
    metric = np.stack([path.c1 * scale[:, 0], path.c2 * scale[:, 1]], axis=-1)
    _, _, vt = np.linalg.svd(metric - metric.mean(axis=0), full_matrices=False)
    from_vertical = np.degrees(np.arctan2(abs(vt[0, 0]), abs(vt[0, 1])))
    if from_vertical <= ORIENTATION_TOLERANCE_DEG:
        return "vertical"
    return "horizontal" if from_vertical >= 90.0 - ORIENTATION_TOLERANCE_DEG else "diagonal"


def _path_json(chart: Chart, path: CrackPath) -> dict:
    points = chart.point(path.chart, path.c1, path.c2)
    return {"polyline_m": np.round(points, 6).tolist(), "widths_mm": np.round(path.widths_m * 1000.0, 5).tolist()}


def crack_truth(chart: Chart, crack: Crack, images: list[str], gsd_mm: float) -> dict:
    """One entry of ``cracks``: geometry, length and width statistics over the main path and branches."""
    lengths, areas, sampled = [], [], []
    for path in crack.paths:
        s = arc_length(chart.point(path.chart, path.c1, path.c2)) * 1000.0
        w = path.widths_m * 1000.0
        lengths.append(s[-1])
        areas.append(np.sum(np.diff(s) * (w[1:] + w[:-1]) / 2.0))  # trapezoid rule for the integral of w ds
        sampled.append(np.interp(np.arange(0.05, s[-1], 0.1), s, w) if s[-1] > 0.1 else w)
    length, area = float(sum(lengths)), float(sum(areas))
    widths = np.concatenate(sampled)
    main = crack.main
    s_main = arc_length(chart.point(main.chart, main.c1, main.c2))
    middle = int(np.searchsorted(s_main, s_main[-1] / 2.0))
    max_width = float(max(path.widths_m.max() for path in crack.paths) * 1000.0)
    return {
        "id": crack.id,
        "length_mm": round(length, 3),
        "max_width_mm": round(max_width, 4),
        "mean_width_mm": round(area / length, 4) if length > 0 else round(max_width, 4),
        "median_width_mm": round(float(np.median(widths)), 4),
        "p95_width_mm": round(float(np.percentile(widths, 95)), 4),
        "area_mm2": round(area, 3),
        **_path_json(chart, main),
        "branches": [_path_json(chart, branch) for branch in crack.branches],
        "location": chart.location(main.chart, float(main.c1[middle]), float(main.c2[middle])),
        "orientation": _orientation(chart, crack),
        "images": images,
        "confidence": 1.0,
        "width_uncertainty_mm": 0.0,
        "below_resolution": bool(max_width < gsd_mm),
    }


def ground_truth(chart: Chart, cracks: list[Crack], images: dict[str, list[str]], origin: dict[str, float] | None,
                 gsd_mm: float, marks: list[tuple[str, CrackPath]] = ()) -> dict:
    """The ``ground_truth.json`` document; ``images`` lists per crack id the images that show it.

    ``marks`` (kind, path): the distractors painted on the surface, listed under ``distractors``
    so that an evaluation can tell a false crack on a distractor from one on plain concrete.
    """
    document = {"schema": CRACKS_SCHEMA, "frame": "ENU", "gsd_mm": round(gsd_mm, 5),
                "cracks": [crack_truth(chart, crack, images.get(crack.id, []), gsd_mm) for crack in cracks],
                "distractors": [{"kind": kind, **_path_json(chart, path)} for kind, path in marks]}
    if origin is not None:
        document["origin"] = {key: origin[key] for key in ("lat", "lon", "alt_m")}
    return document


def write_colmap_model(folder: Path, intr: Intrinsics, poses: list[tuple[str, Pose]]) -> Path:
    """cameras.txt (one camera), images.txt (one line per image, no 2-D points), empty points3D.txt."""
    params = " ".join(f"{v:.10g}" for v in intr.colmap_params())
    write_text_atomic(folder / "cameras.txt", "# Camera list with one line of data per camera:\n"
                      "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                      f"1 {intr.model} {intr.width} {intr.height} {params}\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for image_id, (name, pose) in enumerate(poses, start=1):
        q, t = pose.quaternion_wxyz(), pose.translation
        lines.append(f"{image_id} {' '.join(f'{v:.12g}' for v in (*q, *t))} 1 {name}")
        lines.append("")
    write_text_atomic(folder / "images.txt", "\n".join(lines) + "\n")
    write_text_atomic(folder / "points3D.txt", "# 3D point list with one line of data per point:\n"
                      "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n")
    return folder
