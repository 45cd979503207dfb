"""Benchmark: the binocular rig (issue 23) over distance, tilt to the surface and baseline, against the truth.

usage: python tests/benchmarks/bench_rig.py [--scene workflows/scenes/rig_wall.yaml] [--scale 0.5] [--seed S]
       [--scene-cracks] [--only NAME,NAME...] [--diagnose] [--pair-repeats N] [-w WORK] [--json OUT.json]

One axis at a time round the centre (1 m, 15°, 0.2 m): distance 0.5 / 2 / 3 m, tilt 0 / 30 / 40°,
baseline 0.1 / 0.4 m, nine configurations. The toe-in follows the baseline so that the axes
cross where the scene's do (0.2 m at 5°: 2.29 m out). For each configuration a variant of the
scene is written with that rig and a crack layout drawn from ``--seed`` (new and printed unless
given; ``--scene-cracks`` keeps the scene's own cracks, which only fit the view at about 1 m),
then ``simulate-rig``, ``calibrate-rig`` on its boards and ``pair`` with the calibrated rig run
in this process through the CLI, and ``cracks.json`` is scored against ``ground_truth.json``:

- each measured crack goes to the true crack its points lie nearest (median distance, within
  ``max(5 mm, 3 px)``); a true crack's measured length and max width are the sum and the max
  over the measured cracks it got (a crack the segmentation found in pieces counts whole);
- recall: the share of the true length (main paths and branches) within ``max(2 mm, 2 px)`` of
  a measured polyline; precision: the share of the measured length within that of a true crack;
- max-width error only where the true max width is at least 2 px (``width_mm / gsd_mm``, the
  truth's GSD across the axis at the target);
- plane: the measured plane's distance from the left optical centre against the true one's;
- calibration: the RMS reprojection error and the baseline against the true rig's.

``--pair-repeats N`` runs each pair N times and reports the best of its ``timings_s.total`` (the rest in
``pair_s_runs``): on shared cores one run's time is mostly what else runs beside it.

``--diagnose`` adds, per configuration, where the segmentation loses the true crack: the share of
the true centreline (projected with the true rig, in bins of true width in pixels) within 2 px of
the CNN's area of interest, of Otsu's raw mask, of the pixel-filtered mask, of the final mask and
of the skeleton the lengths are measured on.

Cost on 2 shared cores (2026-12-22): ``--scale 0.5`` (1296 x 972 px, GSD 0.71 mm at 1 m) about 35 s a
configuration, 5.3 min for the nine; ``--scale 1`` (the 5-MP camera, 0.36 mm) about 68 s, 10 min for the nine.
On 2026-12-25, beside two other jobs at a load of 5 to 6: 218 s for the nine at 0.5, 408 s for three at 1 with
``--pair-repeats 3``.

The full SfM route on the same scene (a mission of ``towerscan demo``) is not run here: it
simulates and reconstructs tens of images per configuration, far past this benchmark's budget.
"""

from __future__ import annotations

import argparse
import json
import math
import secrets
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from cli.main import main as towerscan  # noqa: E402

DEFAULT_SCENE = REPO / "workflows" / "scenes" / "rig_wall.yaml"
CROSSING_M = 0.2 / math.tan(math.radians(5.0))
"""Where the scene's optical axes cross (baseline 0.2 m, toe-in 5°); every baseline keeps it."""
WIDTH_RANGE_MM = (0.3, 3.0)
"""Max widths of the drawn cracks (log-uniform, one crack per stratum of the log range)."""
CRACKS_PER_LAYOUT = 4
WINDOW = (0.28, 0.2)
"""Half-width and half-height of the window the cracks are drawn in round the target, in units of the distance:
inside the left image at every tilt swept (the near side of a 40° view reaches 0.43 distances from the target)."""
LENGTH_RANGE = (0.12, 0.3)
"""Crack lengths (the polyline before its meander), in units of the distance."""
MIN_GAP = 0.05
"""Two cracks keep this apart (units of the distance), so the scoring can tell them apart."""
ASSIGN_TOLERANCE = (5.0, 3.0)
"""(mm, px): a measured crack belongs to the true crack its points lie nearest, if the median is within the larger."""
RECALL_TOLERANCE = (2.0, 2.0)
"""(mm, px): a true point is found when a measured polyline passes within the larger of these."""
MIN_WIDTH_PX = 2.0
"""The max-width criterion holds for cracks at least this many pixels wide."""
DIAGNOSE_TOLERANCE_PX = 2.0
WIDTH_BINS_PX = (0.0, 0.5, 1.0, 2.0, math.inf)


@dataclass(frozen=True)
class RigConfig:
    """One configuration of the sweep."""

    name: str
    distance_m: float
    tilt_deg: float
    baseline_m: float

    @property
    def toe_in_deg(self) -> float:
        """The toe-in that crosses the axes at ``CROSSING_M``."""
        return round(math.degrees(math.atan2(self.baseline_m, CROSSING_M)), 4)


def sweep() -> list[RigConfig]:
    """The centre, then one axis at a time: distance, tilt, baseline."""
    centre = {"distance_m": 1.0, "tilt_deg": 15.0, "baseline_m": 0.2}
    configs = [RigConfig("centre", **centre)]
    configs += [RigConfig(f"d{d:g}", **{**centre, "distance_m": d}) for d in (0.5, 2.0, 3.0)]
    configs += [RigConfig(f"tilt{t:g}", **{**centre, "tilt_deg": t}) for t in (0.0, 30.0, 40.0)]
    configs += [RigConfig(f"b{b:g}", **{**centre, "baseline_m": b}) for b in (0.1, 0.4)]
    return configs


# --- the scene variant ------------------------------------------------------------------------------------


def _widths(rng: np.random.Generator, peak_mm: float, n: int) -> list[float]:
    """Widths at ``n`` points: ``peak_mm`` in the middle, tapering to 40 % at the tips, never under the range."""
    taper = 0.4 + 0.6 * np.sin(np.linspace(0.0, 1.0, n) * math.pi)
    jitter = np.exp(rng.normal(0.0, 0.1, n))
    return [round(float(np.clip(peak_mm * t * j, WIDTH_RANGE_MM[0], WIDTH_RANGE_MM[1])), 4)
            for t, j in zip(taper, jitter, strict=True)]


def _walk(rng: np.random.Generator, start: np.ndarray, angle: float, length: float, n: int) -> np.ndarray:
    """``n`` points (x, h) from ``start``, heading ``angle`` and bending a little at every step."""
    points = [start]
    for _ in range(n - 1):
        angle += rng.normal(0.0, math.radians(12.0))
        points.append(points[-1] + length / (n - 1) * np.array([math.cos(angle), math.sin(angle)]))
    return np.array(points)


def draw_layout(seed: int) -> list[dict[str, Any]]:
    """``CRACKS_PER_LAYOUT`` cracks in units of the distance round the target: points (x, h), widths in mm
    (one max width per stratum of the log width range), a meander of 0-1 mm on half of them."""
    rng = np.random.default_rng([seed, 0x216])
    low, high = (math.log(w) for w in WIDTH_RANGE_MM)
    strata = rng.permutation(CRACKS_PER_LAYOUT)
    layout: list[dict[str, Any]] = []
    dense: list[np.ndarray] = []
    for _ in range(1000):
        if len(layout) == CRACKS_PER_LAYOUT:
            break
        n = int(rng.integers(3, 6))
        start = rng.uniform(-1.0, 1.0, 2) * WINDOW
        points = _walk(rng, start, float(rng.uniform(0.0, 2.0 * math.pi)), float(rng.uniform(*LENGTH_RANGE)), n)
        if np.any(np.abs(points) > WINDOW):
            continue
        line = np.concatenate([np.linspace(a, b, 20) for a, b in zip(points[:-1], points[1:], strict=True)])
        if any(np.min(np.linalg.norm(line[:, None] - other[None], axis=-1)) < MIN_GAP for other in dense):
            continue
        stratum = int(strata[len(layout)])
        peak = math.exp(low + (stratum + float(rng.uniform())) * (high - low) / CRACKS_PER_LAYOUT)
        layout.append({"points": points, "widths_mm": _widths(rng, peak, n),
                       "tortuosity_mm": round(float(rng.uniform(0.2, 1.0)), 3) if rng.random() < 0.5 else None})
        dense.append(line)
    return layout


def scene_variant(base: dict[str, Any], config: RigConfig, layout: list[dict[str, Any]] | None,
                  seed: int) -> dict[str, Any]:
    """The scene with the configuration's rig, fresh texture and sensor seeds and the layout at its distance
    (None: the scene's own cracks)."""
    scene = json.loads(json.dumps(base))
    scene["rig"].update(distance_m=config.distance_m, tilt_deg=config.tilt_deg, baseline_m=config.baseline_m,
                        toe_in_deg=config.toe_in_deg)
    scene["surface"]["seed"] = seed % (1 << 30)
    scene.setdefault("simulation", {})["seed"] = (seed * 7919 + 1) % (1 << 30)
    if layout is not None:
        face, u0, h0 = scene["rig"]["target"]
        cracks = []
        for number, crack in enumerate(layout, start=1):
            points = [[face, round(float(u0 + config.distance_m * x), 5), round(float(h0 + config.distance_m * h), 5)]
                      for x, h in crack["points"]]
            entry = {"id": f"K{number}", "points": points, "width_mm": crack["widths_mm"]}
            if crack["tortuosity_mm"]:
                entry["tortuosity_mm"] = crack["tortuosity_mm"]
            cracks.append(entry)
        scene["cracks"] = cracks
    return scene


# --- scoring ----------------------------------------------------------------------------------------------


def resample(polyline: np.ndarray, step_m: float) -> np.ndarray:
    """Points along a polyline (N, 3) at most ``step_m`` apart, its vertices kept."""
    polyline = np.asarray(polyline, dtype=float).reshape(-1, 3)
    if len(polyline) < 2:
        return polyline
    pieces = []
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step_m))
        pieces.append(a + np.arange(n)[:, None] / n * (b - a))
    return np.concatenate([*pieces, polyline[-1:]])


def crack_paths(crack: dict[str, Any]) -> list[np.ndarray]:
    """Main path and branches of a ``towerscan.cracks/1`` crack, (N, 3) metres each."""
    return [np.asarray(crack["polyline_m"], dtype=float).reshape(-1, 3)] + [
        np.asarray(b["polyline_m"], dtype=float).reshape(-1, 3) for b in crack.get("branches", [])]


def weighted_points(paths: list[np.ndarray], step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), the length each stands for (N,), metres) of resampled paths."""
    points, weights = [], []
    for path in paths:
        dense = resample(path, step_m)
        if len(dense) < 2:
            continue
        steps = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        weight = np.concatenate([[0.0], steps / 2.0]) + np.concatenate([steps / 2.0, [0.0]])
        points.append(dense)
        weights.append(weight)
    if not points:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(points), np.concatenate(weights)


def covered_share(points: np.ndarray, weights: np.ndarray, others: np.ndarray, tolerance_m: float) -> float | None:
    """Share of the length ``weights`` stand for whose points lie within ``tolerance_m`` of ``others``."""
    if weights.sum() <= 0:
        return None
    if len(others) == 0:
        return 0.0
    near = cKDTree(others).query(points, distance_upper_bound=tolerance_m)[0] <= tolerance_m
    return float(weights[near].sum() / weights.sum())


def percent_error(measured: float, true: float) -> float:
    return 100.0 * (measured - true) / true


def score(truth: dict[str, Any], measured: dict[str, Any]) -> dict[str, Any]:
    """Per true crack and overall: lengths, max widths, recall and precision, the plane (see the module's doc)."""
    gsd_mm = float(truth["gsd_mm"])
    assign_m = max(ASSIGN_TOLERANCE[0], ASSIGN_TOLERANCE[1] * gsd_mm) / 1000.0
    recall_m = max(RECALL_TOLERANCE[0], RECALL_TOLERANCE[1] * gsd_mm) / 1000.0
    step_m = min(0.5, gsd_mm / 2.0) / 1000.0
    true_dense = [weighted_points(crack_paths(c), step_m) for c in truth["cracks"]]
    true_trees = [cKDTree(points) for points, _ in true_dense]
    found = [weighted_points(crack_paths(c), step_m) for c in measured["cracks"]]
    owner: list[int | None] = []
    for points, _ in found:
        medians = [float(np.median(tree.query(points)[0])) if len(points) else math.inf for tree in true_trees]
        best = int(np.argmin(medians)) if medians else 0
        owner.append(best if medians and medians[best] <= assign_m else None)
    all_found = np.concatenate([p for p, _ in found]) if found else np.zeros((0, 3))
    rows = []
    for index, (crack, (points, weights)) in enumerate(zip(truth["cracks"], true_dense, strict=True)):
        mine = [m for m, o in zip(measured["cracks"], owner, strict=True) if o == index]
        length = sum(float(m["length_mm"]) for m in mine)
        max_width = max((float(m["max_width_mm"]) for m in mine), default=0.0)
        width_px = float(crack["max_width_mm"]) / gsd_mm
        recall = covered_share(points, weights, all_found, recall_m)
        rows.append({
            "id": crack["id"], "true_length_mm": crack["length_mm"], "length_mm": round(length, 2),
            "length_err_pct": round(percent_error(length, crack["length_mm"]), 2) if mine else None,
            "true_max_width_mm": crack["max_width_mm"], "max_width_mm": round(max_width, 3),
            "width_px": round(width_px, 2),
            "max_width_err_pct": (round(percent_error(max_width, crack["max_width_mm"]), 2)
                                  if mine and width_px >= MIN_WIDTH_PX else None),
            "recall": None if recall is None else round(recall, 3), "pieces": len(mine),
            # The length over the part found: a metric scale error shows here, a segmentation gap does not.
            "length_vs_found_pct": (round(percent_error(length, recall * crack["length_mm"]), 2)
                                    if mine and recall else None)})
    true_points = np.concatenate([p for p, _ in true_dense]) if true_dense else np.zeros((0, 3))
    true_weights = np.concatenate([w for _, w in true_dense]) if true_dense else np.zeros(0)
    found_weights = np.concatenate([w for _, w in found]) if found else np.zeros(0)
    plane = truth["plane"]
    true_distance = abs(float(np.dot(plane["normal"], plane["point_m"])))
    surface = measured["surface"]
    normal_angle = math.degrees(math.acos(min(1.0, abs(float(np.dot(plane["normal"], surface["normal"]))))))
    lengths = [r["length_err_pct"] for r in rows if r["length_err_pct"] is not None]
    widths = [r["max_width_err_pct"] for r in rows if r["max_width_err_pct"] is not None]
    return {
        "gsd_mm": gsd_mm, "assign_tolerance_mm": round(assign_m * 1000, 3),
        "recall_tolerance_mm": round(recall_m * 1000, 3),
        "cracks": rows,
        "recall": covered_share(true_points, true_weights, all_found, recall_m),
        "precision": (covered_share(all_found, found_weights, true_points, recall_m) if len(all_found) else None),
        "measured_cracks": len(measured["cracks"]), "unassigned_cracks": sum(o is None for o in owner),
        "length_err_pct_max_abs": max((abs(v) for v in lengths), default=None),
        "length_err_pct_median": float(np.median(lengths)) if lengths else None,
        "max_width_err_pct_max_abs": max((abs(v) for v in widths), default=None),
        "wide_cracks": len(widths),
        "plane_distance_m": surface["distance_m"], "true_plane_distance_m": round(true_distance, 6),
        "plane_distance_err_pct": round(percent_error(surface["distance_m"], true_distance), 4),
        "plane_normal_err_deg": round(normal_angle, 4),
        "pair_s": measured["timings_s"]["total"], "timings_s": measured["timings_s"],
    }


def calibration_score(calibrated: Path, true: Path) -> dict[str, Any]:
    """RMS of the calibration, its baseline and focal length against the true rig's."""
    from stereo.rig import read_rig

    rig, truth = read_rig(calibrated), read_rig(true)
    return {"rms_px": rig.rms_px, "pairs_used": rig.pairs_used,
            "baseline_err_pct": round(percent_error(rig.baseline_m, truth.baseline_m), 4),
            "focal_err_pct": round(percent_error(float(rig.left.matrix[0, 0]), float(truth.left.matrix[0, 0])), 4)}


# --- where the segmentation loses the crack ------------------------------------------------------------


def _near(mask: np.ndarray, pixels: np.ndarray, tolerance_px: float) -> np.ndarray:
    """Whether each pixel (N, 2; x, y, OpenCV's convention) has a set pixel of ``mask`` within ``tolerance_px``."""
    size = 2 * math.ceil(tolerance_px) + 1
    grown = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    cols, rows = np.round(pixels).astype(int).T
    return grown[rows, cols].astype(bool)


def diagnose(data: Path, truth: dict[str, Any]) -> dict[str, Any]:
    """Share of the true centreline (by true width in px) near each stage of the left image's segmentation."""
    from segmentation.io import read_gray
    from segmentation.model import fuse_for_inference, load_checkpoint, resolve_device
    from segmentation.refine import filter_grid, otsu_in_aoi, pixel_filter, refine
    from segmentation.segment import SegmentConfig
    from segmentation.skeleton import skeleton_segments
    from segmentation.tiling import predict_grid
    from stereo.rig import read_rig

    config = SegmentConfig()
    gray = read_gray(data / "left" / "pair_000.jpg")
    model = fuse_for_inference(load_checkpoint(config.weights)[0])
    probs, geometry = predict_grid(model, gray, config.patch_px, config.batch_size, resolve_device(config.device),
                                   config.flip_average_above)
    aoi = geometry.to_pixels(filter_grid(probs, config.refine), *gray.shape)
    raw, _ = otsu_in_aoi(gray, aoi, config.refine)
    filtered = pixel_filter(raw, config.refine)
    mask, _, _ = refine(gray, probs, geometry, config.refine)
    skeleton = np.zeros(gray.shape, bool)
    for segment in skeleton_segments(mask, config.min_spur_px, config.border_px):
        skeleton[segment.pixels[:, 0], segment.pixels[:, 1]] = True
    stages = {"aoi": aoi, "otsu": raw, "filtered": filtered, "mask": mask, "skeleton": skeleton}

    rig = read_rig(data / "rig.yaml")
    gsd_mm = float(truth["gsd_mm"])
    height, width = gray.shape
    pixels, widths_px = [], []
    for crack in truth["cracks"]:
        paths = [(np.asarray(crack["polyline_m"]), np.asarray(crack["widths_mm"]))] + [
            (np.asarray(b["polyline_m"]), np.asarray(b["widths_mm"])) for b in crack["branches"]]
        for points, widths in paths:
            uv = cv2.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), rig.left.matrix,
                                   rig.left.distortion)[0].reshape(-1, 2)
            # The width in px at the point's own depth (the truth's GSD is the target's).
            pixels.append(uv)
            widths_px.append(widths / (points[:, 2] * 1000.0 / float(rig.left.matrix[0, 0])))
    uv, wpx = np.concatenate(pixels), np.concatenate(widths_px)
    inside = ((uv[:, 0] >= config.border_px) & (uv[:, 0] < width - config.border_px)
              & (uv[:, 1] >= config.border_px) & (uv[:, 1] < height - config.border_px))
    uv, wpx = uv[inside], wpx[inside]
    near = {name: _near(stage, uv, DIAGNOSE_TOLERANCE_PX) for name, stage in stages.items()}
    bins = []
    for low, high in zip(WIDTH_BINS_PX[:-1], WIDTH_BINS_PX[1:], strict=True):
        chosen = (wpx >= low) & (wpx < high)
        if chosen.any():
            bins.append({"width_px": [low, high], "points": int(chosen.sum()),
                         **{name: round(float(hit[chosen].mean()), 3) for name, hit in near.items()}})
    return {"gsd_mm": gsd_mm, "centreline_points": int(len(uv)),
            "all": {name: round(float(hit.mean()), 3) for name, hit in near.items()}, "by_width": bins,
            "mask_px": int(mask.sum()), "aoi_px": int(aoi.sum())}


# --- the run ----------------------------------------------------------------------------------------------


def run_config(config: RigConfig, base: dict[str, Any], layout: list[dict[str, Any]] | None, seed: int,
               scale: float, work: Path, diagnosis: bool, pair_repeats: int = 1) -> dict[str, Any]:
    """Simulate, calibrate, measure and score one configuration in ``work/<name>``."""
    folder = work / config.name
    folder.mkdir(parents=True, exist_ok=True)
    scene_path = folder / "scene.yaml"
    scene_path.write_text(yaml.safe_dump(scene_variant(base, config, layout, seed), sort_keys=False,
                                         default_flow_style=None, width=120))
    data, out = folder / "data", folder / "out"
    started = time.perf_counter()
    if towerscan(["simulate-rig", str(scene_path), "-o", str(data), "--scale", str(scale)]) != 0:
        return {"config": asdict(config), "error": "simulate-rig failed"}
    simulated = time.perf_counter()
    board = base["rig"].get("board", {"cols": 9, "rows": 6, "square_mm": 25.0})
    calibrated = folder / "calibrated_rig.yaml"
    if towerscan(["calibrate-rig", str(data / "calibration"), "--board", f"{board['cols']}x{board['rows']}",
                  "--square-mm", str(board["square_mm"]), "-o", str(calibrated)]) != 0:
        return {"config": asdict(config), "error": "calibrate-rig failed"}
    calibrated_at = time.perf_counter()
    pair_args = ["pair", str(data / "left" / "pair_000.jpg"), str(data / "right" / "pair_000.jpg"),
                 "--rig", str(calibrated), "-o", str(out)]
    if towerscan(pair_args) != 0:
        return {"config": asdict(config), "error": "pair failed"}
    paired = time.perf_counter()
    truth = json.loads((data / "ground_truth.json").read_text())
    measured = json.loads((out / "cracks.json").read_text())
    # Best of ``pair_repeats`` (the same pair again): on shared cores one run's time is mostly its neighbours'.
    pair_runs = [measured["timings_s"]["total"]]
    for _ in range(pair_repeats - 1):
        towerscan(pair_args)
        pair_runs.append(json.loads((out / "cracks.json").read_text())["timings_s"]["total"])
    row = {"config": {**asdict(config), "toe_in_deg": config.toe_in_deg}, **score(truth, measured),
           "calibration": calibration_score(calibrated, data / "rig.yaml"),
           "wall_s": {"simulate": round(simulated - started, 2), "calibrate": round(calibrated_at - simulated, 2),
                      "pair_with_pdf": round(paired - calibrated_at, 2)},
           "image_size": truth["image_size"], "pair_s": min(pair_runs), "pair_s_runs": pair_runs}
    if diagnosis:
        row["diagnosis"] = diagnose(data, truth)
    return row


def _cell(value: float | int | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}g}"


def print_table(rows: list[dict[str, Any]]) -> None:
    """One line per configuration, then one per true crack."""
    print(f"\n{'config':<8}{'d_m':>5}{'tilt':>5}{'b_m':>5}{'gsd':>6}{'rms_px':>7}{'plane%':>8}{'recall':>7}"
          f"{'prec':>6}{'len%med':>8}{'len%max':>8}{'w%max':>7}{'n_w':>4}{'found':>6}{'pair_s':>7}")
    for row in rows:
        c = row["config"]
        if "error" in row:
            print(f"{c['name']:<8} {row['error']}")
            continue
        print(f"{c['name']:<8}{c['distance_m']:>5g}{c['tilt_deg']:>5g}{c['baseline_m']:>5g}{row['gsd_mm']:>6.2f}"
              f"{_cell(row['calibration']['rms_px']):>7}{row['plane_distance_err_pct']:>8.3f}"
              f"{_cell(row['recall']):>7}{_cell(row['precision'], 2):>6}{_cell(row['length_err_pct_median']):>8}"
              f"{_cell(row['length_err_pct_max_abs']):>8}{_cell(row['max_width_err_pct_max_abs']):>7}"
              f"{row['wide_cracks']:>4}{row['measured_cracks']:>6}{row['pair_s']:>7.2f}")
    print(f"\n{'config':<8}{'crack':<6}{'L_true':>8}{'L_meas':>8}{'len%':>7}{'recall':>7}{'pieces':>7}"
          f"{'L/found%':>9}{'w_true':>7}{'w_meas':>7}{'w_px':>6}{'w%':>7}")
    for row in rows:
        for crack in row.get("cracks", []):
            print(f"{row['config']['name']:<8}{crack['id']:<6}{crack['true_length_mm']:>8.1f}{crack['length_mm']:>8.1f}"
                  f"{_cell(crack['length_err_pct']):>7}{_cell(crack['recall']):>7}{crack['pieces']:>7}"
                  f"{_cell(crack['length_vs_found_pct']):>9}{crack['true_max_width_mm']:>7.2f}"
                  f"{crack['max_width_mm']:>7.2f}{crack['width_px']:>6.2f}{_cell(crack['max_width_err_pct']):>7}")
    diagnosed = [row for row in rows if "diagnosis" in row]
    if diagnosed:
        print(f"\nshare of the true centreline within {DIAGNOSE_TOLERANCE_PX:g} px of each segmentation stage")
        print(f"{'config':<8}{'width_px':<10}{'points':>7}{'aoi':>6}{'otsu':>6}{'filt':>6}{'mask':>6}{'skel':>6}")
        for row in diagnosed:
            d = row["diagnosis"]
            for entry in [{"width_px": "all", "points": d["centreline_points"], **d["all"]}, *d["by_width"]]:
                bounds = entry["width_px"]
                label = bounds if isinstance(bounds, str) else f"{bounds[0]:g}-{bounds[1]:g}"
                print(f"{row['config']['name']:<8}{label:<10}{entry['points']:>7}{entry['aoi']:>6.2f}"
                      f"{entry['otsu']:>6.2f}{entry['filtered']:>6.2f}{entry['mask']:>6.2f}{entry['skeleton']:>6.2f}")


def main(argv: list[str] | None = None) -> int:
    """Run the sweep (or the configurations ``--only`` names), print the tables, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, default=DEFAULT_SCENE)
    parser.add_argument("--scale", type=float, default=0.5, help="pixel scale of the rig camera (default 0.5)")
    parser.add_argument("--seed", type=int, default=None, help="crack layout and texture seed (default: new)")
    parser.add_argument("--scene-cracks", action="store_true", help="the scene's own cracks, not a drawn layout")
    parser.add_argument("--only", default="", help="configuration names separated by commas")
    parser.add_argument("--diagnose", action="store_true", help="where the segmentation loses the true cracks")
    parser.add_argument("--pair-repeats", type=int, default=1, help="run each pair this many times, report the best")
    parser.add_argument("-w", "--work", type=Path, default=None, help="keep the data here (default: a temp dir)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    seed = args.seed if args.seed is not None else secrets.randbits(31)
    print(f"seed: {seed}  scale: {args.scale}", flush=True)
    base = yaml.safe_load(args.scene.read_text())
    configs = sweep()
    if args.only:
        names = args.only.split(",")
        configs = [c for c in configs if c.name in names]
    layout = None if args.scene_cracks else draw_layout(seed)
    rows = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_rig_") as scratch:
        work = args.work or Path(scratch)
        for config in configs:
            row = run_config(config, base, layout, seed, args.scale, work, args.diagnose, args.pair_repeats)
            rows.append(row)
            print(f"{config.name}: done at {time.perf_counter() - started:.0f} s", flush=True)
    total = time.perf_counter() - started
    print_table(rows)
    print(f"\n{len(rows)} configurations in {total:.0f} s at scale {args.scale}")
    if args.json:
        document = {"seed": seed, "scale": args.scale, "scene": str(args.scene), "scene_cracks": args.scene_cracks,
                    "total_s": round(total, 1), "configurations": rows}
        args.json.write_text(json.dumps(document, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
