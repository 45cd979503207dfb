"""``towerscan evaluate``: detected cracks against the simulator's truth, matched by surface proximity.

A detected crack belongs to the true crack that most of its resampled polyline points
lie within ``tolerance`` of (default: 3 GSD, at least 5 mm); a detection near no true
crack is a false positive; a true crack with two detections counts one duplicate.
Lengths compare the sum of a true crack's detections with the true length where the
crack is at least 1 GSD wide (the part a camera can see: the issue's rule for tapering
cracks); widths compare, point by point, where the true width is at least 2 GSD.
Pure computations on the two documents; ``evaluate_files`` adds the file I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.atomic import write_json_atomic
from core.documents import read_document
from geometry.polylines import resample

EVALUATION_SCHEMA = "towerscan.evaluation/1"
CRACKS_SCHEMA = "towerscan.cracks/1"


@dataclass(frozen=True)
class Polyline:
    """Points (N, 3) in metres and the width (mm) at each point."""

    points: np.ndarray
    widths_mm: np.ndarray

    def resampled(self, spacing_m: float) -> Polyline:
        """Points every ``spacing_m`` along the polyline (widths interpolated), both ends kept."""
        return Polyline(*resample(self.points, self.widths_mm, spacing_m))

    @property
    def length_m(self) -> float:
        """Length along the polyline."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


def crack_polylines(crack: dict[str, Any]) -> list[Polyline]:
    """The main path and every branch of a crack of the ``towerscan.cracks/1`` contract."""
    paths = [(crack["polyline_m"], crack["widths_mm"])]
    paths += [(branch["polyline_m"], branch["widths_mm"]) for branch in crack.get("branches", [])]
    return [Polyline(np.asarray(p, dtype=float).reshape(-1, 3), np.asarray(w, dtype=float)) for p, w in paths]


def nearest_on_polylines(points: np.ndarray, polylines: list[Polyline]) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) from each point to the nearest segment of the polylines, and the width (mm) there."""
    best = np.full(len(points), np.inf)
    width = np.zeros(len(points))
    for line in polylines:
        starts, ends = line.points[:-1], line.points[1:]
        if len(starts) == 0:
            starts, ends = line.points, line.points
            w0 = w1 = line.widths_mm
        else:
            w0, w1 = line.widths_mm[:-1], line.widths_mm[1:]
        direction = ends - starts
        length2 = np.maximum(np.einsum("ij,ij->i", direction, direction), 1e-18)
        for chunk in range(0, len(points), 2048):
            block = points[chunk:chunk + 2048]
            t = np.clip(np.einsum("nij,ij->ni", block[:, None, :] - starts[None], direction) / length2, 0.0, 1.0)
            foot = starts[None] + t[..., None] * direction[None]
            distance = np.linalg.norm(block[:, None, :] - foot, axis=2)
            nearest = np.argmin(distance, axis=1)
            rows = np.arange(len(block))
            d = distance[rows, nearest]
            closer = d < best[chunk:chunk + 2048]
            best[chunk:chunk + 2048][closer] = d[closer]
            tn = t[rows, nearest]
            width[chunk:chunk + 2048][closer] = ((1 - tn) * w0[nearest] + tn * w1[nearest])[closer]
    return best, width


def resolved_length_m(line: Polyline, min_width_mm: float) -> float:
    """Length of the part of a polyline at least ``min_width_mm`` wide (widths linear along segments)."""
    dense = line.resampled(max(line.length_m / 2000.0, 1e-4))
    steps = np.linalg.norm(np.diff(dense.points, axis=0), axis=1)
    wide = (dense.widths_mm[:-1] + dense.widths_mm[1:]) / 2.0 >= min_width_mm
    return float(steps[wide].sum())


def _length_where_mm(crack: dict[str, Any], truth_lines: list[Polyline], min_width_mm: float) -> float:
    """Length of a detected crack's polylines along which the nearest true width is at least ``min_width_mm``."""
    total = 0.0
    for line in crack_polylines(crack):
        dense = line.resampled(max(line.length_m / 2000.0, 1e-4))
        middles = (dense.points[1:] + dense.points[:-1]) / 2.0
        _, true_width = nearest_on_polylines(middles, truth_lines)
        steps = np.linalg.norm(np.diff(dense.points, axis=0), axis=1)
        total += float(steps[true_width >= min_width_mm].sum())
    return total * 1000.0


@dataclass(frozen=True)
class _Detection:
    """A detected crack resampled for matching, and the true crack that owns it (None: a false crack)."""

    crack: dict[str, Any]
    points: np.ndarray
    widths_mm: np.ndarray
    owner: int | None


def _match_detections(detected: dict[str, Any], truth_lines: list, tolerance_m: float,
                      spacing_m: float) -> list[_Detection]:
    """Each detection owned by the true crack that holds most of its points within the tolerance (at least half)."""
    detections = []
    for crack in detected.get("cracks", []):
        samples = [line.resampled(spacing_m) for line in crack_polylines(crack)]
        points = np.concatenate([s.points for s in samples])
        widths = np.concatenate([s.widths_mm for s in samples])
        fractions = [float(np.mean(nearest_on_polylines(points, lines)[0] <= tolerance_m)) for lines in truth_lines]
        owner = int(np.argmax(fractions)) if fractions and max(fractions) >= 0.5 else None
        detections.append(_Detection(crack, points, widths, owner))
    return detections


def found_fraction(truth_lines: list[Polyline], detected_lines: list[Polyline], min_width_mm: float,
                   tolerance_m: float, spacing_m: float) -> float | None:
    """Share of a true crack's length at least ``min_width_mm`` wide that lies within ``tolerance_m`` of a detection.

    Unlike the length error it cannot be made good by detecting too much elsewhere: the
    measure of "found over 90 % of its length" (None where no part is that wide).
    """
    samples = [line.resampled(spacing_m) for line in truth_lines]
    points = np.concatenate([s.points for s in samples])
    wide = np.concatenate([s.widths_mm for s in samples]) >= min_width_mm
    if not wide.any():
        return None
    if not detected_lines:
        return 0.0
    return float(np.mean(nearest_on_polylines(points[wide], detected_lines)[0] <= tolerance_m))


def _truth_row(crack: dict[str, Any], main: list, mine: list[_Detection], gsd_mm: float,
               tolerance_m: float, spacing_m: float) -> dict[str, Any]:
    """One true crack against the detections it owns: lengths, share found, localisation, width error."""
    true_length_mm = sum(line.length_m for line in main) * 1000.0
    resolved_mm = sum(resolved_length_m(line, gsd_mm) for line in main) * 1000.0 if gsd_mm else true_length_mm
    row: dict[str, Any] = {"truth_id": crack["id"], "detected_ids": [str(d.crack["id"]) for d in mine],
                           "max_width_mm": crack["max_width_mm"], "length_mm": true_length_mm,
                           "resolved_length_mm": resolved_mm,
                           "resolvable": crack["max_width_mm"] >= gsd_mm,
                           "found_fraction": found_fraction(main, [line for d in mine for line in
                                                                   crack_polylines(d.crack)], gsd_mm, tolerance_m,
                                                           spacing_m)}
    if not mine:
        return row
    points = np.concatenate([d.points for d in mine])
    widths = np.concatenate([d.widths_mm for d in mine])
    distance, true_width = nearest_on_polylines(points, main)
    row["detected_length_mm"] = float(sum(d.crack["length_mm"] for d in mine))
    # The crack's own figures, as a report gives them: the widest of its detections, the length-weighted mean.
    detected_max = max(float(d.crack["max_width_mm"]) for d in mine)
    lengths = np.array([float(d.crack["length_mm"]) for d in mine])
    detected_mean = float(np.average([float(d.crack["mean_width_mm"]) for d in mine],
                                     weights=lengths if lengths.sum() > 0 else None))
    row["detected_max_width_mm"] = detected_max
    row["max_width_rel_err"] = (detected_max - crack["max_width_mm"]) / crack["max_width_mm"]
    if crack.get("mean_width_mm"):
        row["mean_width_rel_err"] = (detected_mean - crack["mean_width_mm"]) / crack["mean_width_mm"]
    row["localization_mm"] = float(np.mean(distance)) * 1000.0
    if resolved_mm > 0:
        # Compare like with like: the detected length where the true crack is at least 1 GSD wide.
        found_resolved_mm = sum(_length_where_mm(d.crack, main, gsd_mm) for d in mine)
        row["detected_resolved_length_mm"] = found_resolved_mm
        row["length_rel_err"] = abs(found_resolved_mm - resolved_mm) / resolved_mm
    wide = true_width >= 2.0 * gsd_mm
    if np.any(wide):
        row["width_rel_err"] = float(np.mean(np.abs(widths[wide] - true_width[wide]) / true_width[wide]))
    return row


def evaluate(detected: dict[str, Any], truth: dict[str, Any], tolerance_mm: float | None = None) -> dict[str, Any]:
    """The ``towerscan.evaluation/1`` document of ``detected`` against ``truth`` (both cracks documents)."""
    gsd_mm = float(truth.get("gsd_mm") or detected.get("gsd_mm") or 0.0)
    tolerance_m = (tolerance_mm if tolerance_mm is not None else max(5.0, 3.0 * gsd_mm)) / 1000.0
    truth_cracks = truth.get("cracks", [])
    truth_lines = [crack_polylines(c) for c in truth_cracks]
    spacing_m = max(tolerance_m / 4.0, 1e-3)  # resampling of detections and truth alike
    detections = _match_detections(detected, truth_lines, tolerance_m, spacing_m)
    false_positives = [str(d.crack["id"]) for d in detections if d.owner is None]
    rows = [_truth_row(crack, truth_lines[index], [d for d in detections if d.owner == index], gsd_mm, tolerance_m,
                       spacing_m) for index, crack in enumerate(truth_cracks)]
    distractors = [[Polyline(np.asarray(d["polyline_m"], float).reshape(-1, 3), np.asarray(d["widths_mm"], float))]
                   for d in truth.get("distractors", [])]
    resolvable = [row for row in rows if row["resolvable"]]

    def mean(key: str) -> float | None:
        values = [row[key] for row in rows if key in row]
        return float(np.mean(values)) if values else None

    return {
        "schema": EVALUATION_SCHEMA,
        "tolerance_mm": tolerance_m * 1000.0,
        "gsd_mm": gsd_mm,
        "recall": (sum(1 for r in resolvable if r["detected_ids"]) / len(resolvable)) if resolvable else 1.0,
        "recall_all": (sum(1 for r in rows if r["detected_ids"]) / len(rows)) if rows else 1.0,
        "precision": (1.0 - len(false_positives) / len(detections)) if detections else 1.0,
        "duplicates": sum(max(0, len(r["detected_ids"]) - 1) for r in rows),
        # As recall: a crack narrower than a pixel is found in stretches, and may be found twice.
        "duplicates_resolvable": sum(max(0, len(r["detected_ids"]) - 1) for r in resolvable),
        "false_positives": false_positives,
        # A false crack that lies mostly on a distractor the simulator painted (a streak, a cable, a frame).
        "false_positives_on_distractors": [
            str(d.crack["id"]) for d in detections if d.owner is None and any(
                np.mean(nearest_on_polylines(d.points, lines)[0] <= tolerance_m + lines[0].widths_mm.max() / 2000.0)
                >= 0.5 for lines in distractors)],
        "length_rel_err_mean": mean("length_rel_err"),
        "width_rel_err_mean": mean("width_rel_err"),
        "localization_mm_mean": mean("localization_mm"),
        "cracks": rows,
    }


def read_cracks(path: Path) -> dict[str, Any]:
    """A ``towerscan.cracks/1`` document; anything else is a one-line :class:`UserError`."""
    return read_document(path, CRACKS_SCHEMA, "cracks")


def evaluate_files(cracks_path: Path, truth_path: Path, out_path: Path | None = None,
                   tolerance_mm: float | None = None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate two files; write ``evaluation.json`` (beside the cracks file unless ``out_path``)."""
    result = evaluate(read_cracks(cracks_path), read_cracks(truth_path), tolerance_mm) | (extra or {})
    write_json_atomic(Path(out_path) if out_path else Path(cracks_path).with_name("evaluation.json"), result)
    return result
