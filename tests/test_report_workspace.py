"""A simulated job workspace for the report tests and benchmark, built from the contracts alone.

The upstream stages do not exist yet, so this module plays them: a real flight plan
(``flightplan.planner``), a cylinder or box mesh from trimesh primitives, cracks.json with
polylines lying on that surface (their lengths and widths computed here, as projection
would), stats.json files per the schemas, and a few small images with their masks and
segmentation features. The tests at the bottom check that what it writes conforms.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml
from PIL import Image, ImageDraw

from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import InspectionSpec
from geometry.specs import BoxSpec, CylinderSpec
from geometry.structures import face_point, round_point
from tests.contracts import assert_conforms

REFERENCE = {"lat": 52.1, "lon": 5.2, "alt_m": 45.0}
CYLINDER = {"type": "cylinder", "base_radius_m": 2.0, "height_m": 10.0, "reference": REFERENCE}
BOX = {"type": "box", "width_m": 3.0, "depth_m": 2.0, "height_m": 8.0, "rotation_deg": 20.0, "reference": REFERENCE}
GSD_MM = 0.12
IMAGE_PX = (320, 240)


def _surface(structure: dict[str, Any], point: tuple) -> np.ndarray:
    """ENU of a surface point: (azimuth, h) on a cylinder, (face, u, h) on a box."""
    if structure["type"] == "box":
        spec = BoxSpec(**structure)
        return face_point(spec, point[0], point[1], point[2])
    return round_point(CylinderSpec(**structure), point[0], point[1])


def _path(structure: dict[str, Any], start: tuple, end: tuple, n: int = 9) -> np.ndarray:
    """Points linear in surface coordinates from ``start`` to ``end`` (a helix segment on a cylinder)."""
    t = np.linspace(0.0, 1.0, n)
    if structure["type"] == "box":
        return np.array([_surface(structure, (start[0], start[1] + (end[1] - start[1]) * s,
                                              start[2] + (end[2] - start[2]) * s)) for s in t])
    return np.array([_surface(structure, (start[0] + (end[0] - start[0]) * s, start[1] + (end[1] - start[1]) * s))
                     for s in t])


def _length_mm(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum() * 1000.0)


def crack_entry(crack_id: str, structure: dict[str, Any], start: tuple, end: tuple, width_mm: tuple[float, float],
                images: list[str], branch: tuple[tuple, tuple] | None = None) -> dict[str, Any]:
    """One cracks.json entry with measurements derived from its own polyline (as projection would)."""
    points = _path(structure, start, end)
    widths = np.linspace(width_mm[0], width_mm[1], len(points))
    length = _length_mm(points)
    d = points[-1] - points[0]
    steep = math.degrees(math.atan2(abs(d[2]), float(np.hypot(d[0], d[1]))))
    orientation = "vertical" if steep > 60 else "horizontal" if steep < 30 else "diagonal"
    if structure["type"] == "box":
        location = {"face": start[0], "u_m": float(start[1]), "height_m": float(start[2])}
    else:
        location = {"azimuth_deg": float(start[0] % 360.0), "height_m": float(start[1])}
    entry = {"id": crack_id, "length_mm": round(length, 2), "max_width_mm": round(float(widths.max()), 3),
             "mean_width_mm": round(float(widths.mean()), 3), "median_width_mm": round(float(np.median(widths)), 3),
             "p95_width_mm": round(float(np.percentile(widths, 95)), 3),
             "area_mm2": round(float(widths.mean()) * length, 1), "polyline_m": points.round(5).tolist(),
             "widths_mm": widths.round(4).tolist(), "location": location, "orientation": orientation,
             "images": images, "confidence": 0.9, "width_uncertainty_mm": 0.03}
    if float(widths.max()) < GSD_MM:
        entry["below_resolution"] = True
    if branch is not None:
        branch_points = _path(structure, *branch, n=5)
        entry["branches"] = [{"polyline_m": branch_points.round(5).tolist(), "widths_mm": [0.15] * 5}]
        entry["orientation"] = "branched"
    return entry


def default_cracks(structure: dict[str, Any], images: list[str]) -> list[dict[str, Any]]:
    """Five well-separated cracks: one per class, one below resolution, one across the north seam."""
    if structure["type"] == "box":
        specs = [("B001", ("north", 0.4, 1.0), ("north", 0.5, 2.5), (1.2, 1.6)),
                 ("B002", ("west", 0.5, 5.0), ("west", 1.6, 5.2), (0.25, 0.28)),
                 ("B003", ("south", 1.0, 2.0), ("south", 1.8, 3.0), (0.5, 0.6)),
                 ("B004", ("east", 0.8, 6.0), ("east", 1.0, 7.0), (0.05, 0.08)),
                 ("B005", ("east", 0.3, 1.0), ("east", 0.4, 2.0), (0.1, 0.15))]
    else:
        specs = [("C001", (40.0, 1.0), (44.0, 3.0), (1.2, 1.6)),
                 ("C002", (110.0, 5.0), (135.0, 5.3), (0.25, 0.28)),
                 ("C003", (200.0, 2.0), (215.0, 3.5), (0.5, 0.6)),
                 ("C004", (280.0, 6.5), (283.0, 8.0), (0.05, 0.08)),
                 ("C005", (355.0, 8.5), (366.0, 8.8), (0.1, 0.15))]
    cracks = []
    for index, (crack_id, start, end, widths) in enumerate(specs):
        branch = None
        if index == 2:
            mid = tuple((a + b) / 2 if not isinstance(a, str) else a for a, b in zip(start, end, strict=True))
            tip = (mid[0], mid[1] + 0.3, mid[2] + 0.4) if structure["type"] == "box" else (mid[0] + 5, mid[1] + 0.5)
            branch = (mid, tip)
        cracks.append(crack_entry(crack_id, structure, start, end, widths, images[index % len(images):][:2], branch))
    return cracks


def cracks_document(cracks: list[dict[str, Any]], origin: bool = True) -> dict[str, Any]:
    """A ``towerscan.cracks/1`` document."""
    doc: dict[str, Any] = {"schema": "towerscan.cracks/1", "frame": "ENU", "gsd_mm": GSD_MM, "cracks": cracks}
    if origin:
        doc["origin"] = dict(REFERENCE)
    return doc


def write_json(path: Path, doc: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1))
    return path


def _write_images(images_dir: Path, segmentation_dir: Path, names: list[str]) -> None:
    """Small concrete-grey images with a dark diagonal crack, its mask and its features."""
    images_dir.mkdir(parents=True, exist_ok=True)
    segmentation_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for index, name in enumerate(names):
        texture = (150 + 20 * rng.standard_normal((IMAGE_PX[1], IMAGE_PX[0], 1))).clip(0, 255).astype(np.uint8)
        picture = Image.fromarray(np.repeat(texture, 3, axis=2))
        skeleton = [(60.0 + 10 * index, 50.0), (150.0, 120.0 + 5 * index), (250.0, 190.0)]
        ImageDraw.Draw(picture).line(skeleton, fill=(40, 40, 40), width=3)
        picture.save(images_dir / name, quality=90)
        mask = Image.new("L", IMAGE_PX, 0)
        ImageDraw.Draw(mask).line(skeleton, fill=255, width=3)
        stem = Path(name).stem
        mask.save(segmentation_dir / f"{stem}.mask.png")
        pairs = [{"skeleton_px": list(p), "edge_px": [[p[0] - 1.5, p[1]], [p[0] + 1.5, p[1]]], "width_px": 3.0}
                 for p in skeleton]
        write_json(segmentation_dir / f"{stem}.features.json", {
            "schema": "towerscan.features/1", "image": name, "width_px": IMAGE_PX[0], "height_px": IMAGE_PX[1],
            "grid": {"rows": 8, "cols": 10, "cell_px": [32, 30], "origin_px": [0, 0]},
            "model": {"name": "gridcnn-lite", "version": "0.1"},
            "segments": [{"id": 1, "skeleton_px": [list(p) for p in skeleton], "pairs": pairs}]})


def make_workspace(root: Path, kind: str = "cylinder", cracks: list[dict[str, Any]] | None = None,
                   images: int = 4, mesh: bool = True, stats: bool = True, plan: bool = True, job: bool = True,
                   origin: bool = True, report: dict[str, Any] | None = None,
                   stage_options: dict[str, Any] | None = None) -> Path:
    """Write a simulated workspace under ``root`` and return it (``root / 'work'``)."""
    structure = CYLINDER if kind == "cylinder" else BOX
    work = root / "work"
    names = [f"IMG_{i:04d}.jpg" for i in range(max(images, 1))]
    crack_list = default_cracks(structure, names) if cracks is None else cracks
    write_json(work / "projection" / "cracks.json", cracks_document(crack_list, origin))
    if images:
        _write_images(root / "images", work / "segmentation", names)
    else:
        (root / "images").mkdir(parents=True, exist_ok=True)
    if job:
        document = {"name": f"tower-{kind}", "structure": structure if origin else
                    {k: v for k, v in structure.items() if k != "reference"},
                    "inputs": {"images": str(root / "images")},
                    "report": report if report is not None else {"site": "Windpark Noord", "inspector": "A. Inspector",
                                                                 "client": "Noord Energy BV"}}
        if stage_options:
            document["stages"] = {"report": stage_options}
        (work / "job.yaml").write_text(yaml.safe_dump(document, sort_keys=False))
    if plan:
        spec = InspectionSpec.model_validate({"structure": structure, "camera": "dji_mavic3",
                                              "mission": {"standoff_m": 3.0, "overlap": 0.6,
                                                          "vertical_overlap": 0.6}})
        write_plan(make_plan(spec), work / "plan.json")
    if mesh:
        if kind == "cylinder":
            shape = trimesh.creation.cylinder(radius=structure["base_radius_m"], height=structure["height_m"],
                                              sections=96)
            shape.apply_translation([0.0, 0.0, structure["height_m"] / 2.0])
        else:
            shape = trimesh.creation.box([structure["width_m"], structure["depth_m"], structure["height_m"]])
            shape.apply_translation([0.0, 0.0, structure["height_m"] / 2.0])
            # Clockwise seen from above by rotation_deg: a negative angle about +z.
            shape.apply_transform(trimesh.transformations.rotation_matrix(-math.radians(structure["rotation_deg"]),
                                                                          [0, 0, 1]))
        shape = shape.subdivide().subdivide()
        (work / "mesh").mkdir(parents=True, exist_ok=True)
        shape.export(work / "mesh" / "mesh.ply")
    if stats:
        write_stats(work, len(names), mesh_triangles=12000)
    return work


def write_stats(work: Path, images: int, mesh_triangles: int) -> None:
    """The stats.json of sfm, mesh, segmentation and projection, per the contracts."""
    write_json(work / "sfm" / "stats.json", {
        "schema": "towerscan.sfm-stats/1", "images_in": images, "images_used": images, "registered": images - 1,
        "unregistered": ["IMG_9999.jpg"], "models": 1, "mean_reprojection_error_px": 0.61, "points": 48213,
        "mean_track_length": 4.2, "georegistration": {"method": "gps+design-radius", "scale": 1.00021,
                                                      "residual_rms_m": 0.0123, "inliers": images - 1,
                                                      "metric": True, "scale_uncertainty": 0.0007},
        "timings_s": {"matching": 12.0, "mapping": 30.5}})
    write_json(work / "mesh" / "stats.json", {
        "schema": "towerscan.mesh-stats/1", "method": "poisson", "vertices": mesh_triangles // 2,
        "triangles": mesh_triangles, "fit": {"type": "cylinder", "params": {"radius_m": 2.001},
                                             "residual_rms_m": 0.0021},
        "dense_points": 1_200_000, "coverage": {"seen_2": 0.97}, "timings_s": {"poisson": 40.0}})
    write_json(work / "segmentation" / "stats.json", {
        "schema": "towerscan.segmentation-stats/1", "images": images, "model": {"name": "gridcnn-lite",
                                                                                "version": "0.1"},
        "thresholds": {"grid": 0.5, "otsu": "auto"}, "cracks_px": 5321, "timings_s": {"inference": 20.0}})
    write_json(work / "projection" / "stats.json", {
        "schema": "towerscan.projection-stats/1", "mode": "surf", "rays_cast": 41000, "rays_full": 100000,
        "overlap_pairs": 12, "homography_pairs": 9, "mesh_pairs": 3, "matched_segments": 20, "linked_segments": 18,
        "hits": 99000, "duplicates_skipped": 1200, "merged": 3, "cracks": 5, "timings_s": {"cast": 3.0}})


def test_simulated_workspace_conforms(tmp_path: Path) -> None:
    for kind in ("cylinder", "box"):
        work = make_workspace(tmp_path / kind, kind=kind, images=2)
        assert_conforms(work / "projection" / "cracks.json", work / "sfm" / "stats.json",
                        work / "mesh" / "stats.json", work / "plan.json",
                        *sorted((work / "segmentation").glob("*.features.json")))


def test_simulated_cracks_lie_on_the_surface(tmp_path: Path) -> None:
    work = make_workspace(tmp_path, kind="box", images=1, stats=False, plan=False)
    mesh = trimesh.load(work / "mesh" / "mesh.ply")
    angle = math.radians(BOX["rotation_deg"])
    unrotate = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    half = np.array([BOX["width_m"], BOX["depth_m"]]) / 2.0
    cracks = json.loads((work / "projection" / "cracks.json").read_text())["cracks"]
    for shape in (np.asarray(mesh.vertices), *(np.asarray(c["polyline_m"]) for c in cracks)):
        # Undo the clockwise rotation; a point on the pier's side has max(|x| / hw, |y| / hd) = 1.
        local = shape[:, :2] @ unrotate.T
        on_side = np.max(np.abs(local) / half, axis=1)
        assert np.all(np.isclose(on_side, 1.0, atol=1e-6) | np.isclose(shape[:, 2], 0.0) |
                      np.isclose(shape[:, 2], BOX["height_m"]))
