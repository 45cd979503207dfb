"""Crack parameters from the merged 3D polylines (CONTRACTS.md, ``towerscan.cracks/1``).

Length is measured along the 3D polylines (main path and branches); width statistics
are weighted by length like the simulator's truth (mean = integral of w ds / L; median
and p95 of w sampled every 0.1 mm), but computed here independently of it, so that an
error in either shows up in the evaluation instead of cancelling out.

The maximum width is that of the widest stretch of crack ``SUSTAINED_RUN_GSD`` long, by
the width it holds along four fifths of it (``geometry.polylines.sustained_max``, the pair
route's rule too; issue 19): one sample at a junction, a branch point, a stain or a
spall, or one bad profile, does not set the class a structure is rated by.
"""

from __future__ import annotations

import math

import numpy as np

from geometry.chart import chart_for
from geometry.polylines import SUSTAINED_RUN_GSD, arc_length, sustained_max
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import box_face_index
from projection.merge import MergedCrack

StructureSpec = CylinderSpec | FrustumSpec | BoxSpec
CALIBRATED_WIDTH_ERROR = ((0.5, 2.9), (1.0, 0.54), (2.0, 0.35), (float("inf"), 0.21))
"""(widths up to this many px, relative error of a crack's max width, one sigma) through the whole chain with
the ``auto`` method: 1.4826 times the median absolute error of the 17 found cracks of six random scenes
(seeds 1253061898, 1465133361, 1736822761, 2106378747, 2108185599, 794693746; scale 0.5, 2026-12-20), none
of them a scene the benchmark reports. The error is mostly a bias, not noise: the grain beside a hairline
and the darker path its mask follows add 0.15-0.2 px, and the max of a crack is taken over its widest
sustained stretch."""

RESOLVED_MAX_ERROR = 0.5
"""A width is resolved where the chain's calibrated error at it is under this (one sigma): above it, a
reported width does not tell one class from the next (0.2 and 0.3 mm boundaries are 50 % apart)."""

EDGE_FLOOR_PX = 1.0
"""Narrowest width the edge method is taken to resolve: one pixel, the usual convention (its half-contrast
crossings are set by the blur below a few pixels; the edge-only ablation's sub-pixel maxima were 2-6 times
the truth)."""


def resolution_floor_px(methods: set[str]) -> float:
    """The narrowest width (px) the job's widths resolve: with the integral method, the upper end of the last
    band of ``CALIBRATED_WIDTH_ERROR`` whose error is ``RESOLVED_MAX_ERROR`` or more (1 px on today's
    calibration: the integral's widths are better than the edges' below a pixel, not yet good enough to
    class them); with the edges alone, ``EDGE_FLOOR_PX``."""
    if "integral" not in methods:
        return EDGE_FLOOR_PX
    floor = 0.0
    for upper_px, error in CALIBRATED_WIDTH_ERROR:
        if error >= RESOLVED_MAX_ERROR:
            floor = upper_px
    return floor


def calibrated_width_error(width_px: float) -> float:
    """Relative error (one sigma) of a crack's max width of ``width_px`` pixels (CALIBRATED_WIDTH_ERROR)."""
    for upper_px, error in CALIBRATED_WIDTH_ERROR:
        if width_px <= upper_px:
            return error
    return CALIBRATED_WIDTH_ERROR[-1][1]


SAMPLE_STEP_MM = 0.1
"""Spacing of the width samples along a path (the truth's too)."""
ORIENTATION_TOLERANCE_DEG = 30.0
"""Within this of the vertical (horizontal) surface direction a crack is vertical (horizontal)."""


def orientation(main: np.ndarray, branched: bool) -> str:
    """vertical / horizontal / diagonal from the principal direction of the main path; branched if it has branches."""
    if branched:
        return "branched"
    if len(main) < 2:
        return "diagonal"
    _, _, vt = np.linalg.svd(main - main.mean(axis=0), full_matrices=False)
    direction = vt[0]
    from_vertical = math.degrees(math.atan2(math.hypot(direction[0], direction[1]), abs(direction[2])))
    if from_vertical <= ORIENTATION_TOLERANCE_DEG:
        return "vertical"
    return "horizontal" if from_vertical >= 90.0 - ORIENTATION_TOLERANCE_DEG else "diagonal"


def location(structure: StructureSpec | None, point: np.ndarray) -> dict[str, float | str]:
    """Where a crack is: azimuth and height (round or unknown structure) or face, u and height (box)."""
    if not isinstance(structure, BoxSpec):
        return {"azimuth_deg": round(math.degrees(math.atan2(point[0], point[1])) % 360.0, 4),
                "height_m": round(float(point[2]), 5)}
    chart = chart_for(structure)
    face = int(box_face_index(structure, point))
    hits = chart.locate(point.reshape(3, 1), np.array([face]))
    return chart.location(face, float(hits.c1[0]), float(hits.c2[0]))


def crack_record(crack_id: str, crack: MergedCrack, structure: StructureSpec | None, gsd_mm: float,
                 seen_in: list[str], floor_mm: float | None = None) -> dict:
    """One entry of ``cracks.json``; ``floor_mm`` is the narrowest width the job's width method resolves
    (:func:`resolution_floor_px` times the GSD; default one GSD)."""
    paths = [(crack.main, crack.main_widths_mm), *crack.branches]
    lengths, areas, sampled = [], [], []
    bridged_mm = 0.0
    for number, (points, widths) in enumerate(paths):
        s = arc_length(points) * 1000.0
        # A bridge (merge.join_collinear) counts in the length; no image measured a width on it.
        seen = np.ones(max(len(points) - 1, 0), dtype=bool)
        if number == 0:
            seen[crack.bridges] = False
            bridged_mm += float(np.diff(s)[~seen].sum())
        lengths.append(s[-1])
        areas.append(float(np.sum((np.diff(s) * (widths[1:] + widths[:-1]) / 2.0)[seen])))
        at = np.arange(SAMPLE_STEP_MM / 2.0, s[-1], SAMPLE_STEP_MM)
        on_seen = seen[np.clip(np.searchsorted(s, at) - 1, 0, max(len(seen) - 1, 0))] if len(seen) else at > 0
        sampled.append(np.interp(at[on_seen], s, widths) if s[-1] > SAMPLE_STEP_MM else widths)
    length, area = float(sum(lengths)), float(sum(areas))
    samples = np.concatenate(sampled)
    max_width = max((sustained_max(widths, SAMPLE_STEP_MM, SUSTAINED_RUN_GSD * gsd_mm)
                     for widths in sampled), default=0.0)
    s_main = arc_length(crack.main) * 1000.0
    middle = crack.main[int(np.searchsorted(s_main, s_main[-1] / 2.0))] if len(crack.main) else crack.main[0]
    # Width uncertainty (issue 19): the spread of the per-image widths about the polyline's, and the
    # method's error at this width in pixels as calibrated through the whole chain, in quadrature.
    floor_mm = gsd_mm if floor_mm is None else floor_mm
    calibrated = calibrated_width_error(max_width / gsd_mm if gsd_mm > 0 else 0.0) * max_width
    uncertainty = math.hypot(crack.width_spread_mm, calibrated)
    below = bool(max_width < floor_mm)
    detected_in = crack.images
    return {
        "id": crack_id,
        "length_mm": round(length, 3),
        "max_width_mm": round(max_width, 4),
        "mean_width_mm": round(area / (length - bridged_mm), 4) if length > bridged_mm else round(max_width, 4),
        "median_width_mm": round(float(np.median(samples)), 4),
        "p95_width_mm": round(float(np.percentile(samples, 95)), 4),
        "area_mm2": round(area, 3),
        "bridged_mm": round(bridged_mm, 3),
        "polyline_m": np.round(crack.main, 6).tolist(),
        "widths_mm": np.round(crack.main_widths_mm, 4).tolist(),
        "branches": [{"polyline_m": np.round(p, 6).tolist(), "widths_mm": np.round(w, 4).tolist()}
                     for p, w in crack.branches],
        "location": location(structure, middle),
        "orientation": orientation(crack.main, bool(crack.branches)),
        "images": detected_in,
        "seen_in": seen_in,
        # Of the images that see the crack, the fraction whose segmentation found it.
        "confidence": round(len(detected_in) / max(len(seen_in), len(detected_in), 1), 3),
        "width_uncertainty_mm": round(uncertainty, 4),
        "below_resolution": below,
        **({"width_upper_bound_mm": round(floor_mm, 4)} if below else {}),
        "segments": [{"image": image, "segment": segment} for image, segment in crack.pieces],
    }
