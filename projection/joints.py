"""Joints and formwork lines are not cracks: long, straight, level (or plumb) lines on the surface.

Seed 002 removes them in the image with a least-squares line filter on the grid; what
slips through (a joint band the CNN marks in pieces) is caught here in 3D, where a
precast segment joint is recognisable for what it is: in the unrolled surface (arc
length around a round structure, distance along a face of a box) it is a straight,
horizontal or vertical line, far longer than it is crooked. A crack that runs along a
joint (the example scene's crack B) wanders off that line by far more than the tolerance,
so it survives.

Straight and level is not enough: the typical bending crack of a tower is exactly that, and a
random scene's level cracks 2-30 mm beside a joint were erased whole. A joint is confirmed by its
own evidence: it runs through. A segment joint goes round the whole structure and a lift joint
across the whole face, so a straight level line that a camera sees end short of, with concrete
beyond its end in view and no line there, is a crack (:func:`ends_in_view`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geometry.chart import BoxChart
from geometry.polylines import resample
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import box_face_index, radius_at
from projection.design import edge_distance_m
from projection.raycast import MeshCaster, PosedCamera

StructureSpec = CylinderSpec | FrustumSpec | BoxSpec


@dataclass(frozen=True)
class JointFilter:
    """Thresholds in metres and degrees (the stage sets them from the GSD)."""

    min_length_m: float
    max_rms_m: float
    max_angle_deg: float = 3.0
    probe_m: float = 0.0
    """Beyond each end of a candidate, the surface is looked at this far and twice this far
    (:func:`ends_in_view`); 0 takes every straight level line for a joint."""
    surface_tolerance_m: float = 0.0
    """A probe is on the surface a camera sees when that camera's ray meets the mesh this close to it."""
    frame_margin_px: float = 0.0
    """A probe this close to a frame's edge is not seen: the segmentation draws no crack within its border
    (``SegmentConfig.border_px``), so a joint it did not take for a line ended there in every view."""
    edge_band_m: float = 0.0
    """On a box, an end this close to a vertical edge is where the line goes round the corner, not where it
    ends: the Poisson mesh runs on past an edge by about 2 cm, and probes beyond it met that lip (a random
    pier's joint, corner to corner across its north face, was reported as a 1.26 m crack)."""


@dataclass(frozen=True)
class ImageLines:
    """The joint and formwork lines the segmentation cut out of one image (``lines`` of ``features.json``)."""

    points_px: np.ndarray
    """(n, 2) centre points every pixel along the lines."""
    reach_px: np.ndarray
    """(n,) how far from each centre point the band and its blurred edge reach (the segmentation's ``reach_px``)."""

    @classmethod
    def from_features(cls, document: dict) -> ImageLines:
        """From a features document; none where it has no ``lines`` (written before 2026-12-22)."""
        points, reach = [np.zeros((0, 2))], [np.zeros(0)]
        for line in document.get("lines", []):
            centre = np.asarray(line["points_px"], dtype=float).reshape(-1, 2)
            every, line_reach = resample(centre, np.full(len(centre), float(line["reach_px"])), 1.0)
            points.append(every)
            reach.append(line_reach)
        return cls(np.concatenate(points), np.concatenate(reach))

    def cover(self, xy: np.ndarray) -> np.ndarray:
        """(k,) True where pixels ``xy`` (k, 2) lie on a line's band."""
        if not len(self.points_px) or not len(xy):
            return np.zeros(len(xy), dtype=bool)
        distance = np.linalg.norm(xy[:, None, :] - self.points_px[None, :, :], axis=2)
        return np.any(distance <= self.reach_px[None, :], axis=1)


def unrolled(structure: StructureSpec | None, points: np.ndarray) -> np.ndarray:
    """(n, 2) surface coordinates in metres: (arc length, height) on a round structure, (distance round the
    perimeter, height) on a box, else a best-fit plane.

    A box's joint runs round its corners: seen across two faces it is two lines at a right angle in 3D,
    one straight line unrolled, as long as it is. Projected into the plane of its points (all at one
    height, so any vertical plane), the line round a corner came out shorter than it is.
    """
    if isinstance(structure, CylinderSpec | FrustumSpec):
        azimuth = np.unwrap(np.arctan2(points[:, 0], points[:, 1]))
        return np.stack([azimuth * radius_at(structure, points[:, 2]), points[:, 2]], axis=1)
    if isinstance(structure, BoxSpec):
        chart = BoxChart(structure)
        around = chart.locate(points.T, box_face_index(structure, points)).tex[0]
        return np.stack([np.unwrap(around, period=chart.seam_m), points[:, 2]], axis=1)
    centred = points - points.mean(axis=0)
    # In the plane of the points, keep the height as the second axis so level lines stay level.
    normal = np.linalg.svd(centred, full_matrices=False)[2][2]
    horizontal = np.cross([0.0, 0.0, 1.0], normal)
    if np.linalg.norm(horizontal) < 1e-9:  # a horizontal surface: any in-plane axes do
        horizontal = np.array([1.0, 0.0, 0.0])
    horizontal /= np.linalg.norm(horizontal)
    return np.stack([centred @ horizontal, centred[:, 2]], axis=1)


def is_joint(points: np.ndarray, structure: StructureSpec | None, limits: JointFilter) -> bool:
    """True when the points form a long straight line within ``max_angle_deg`` of level or plumb."""
    if len(points) < 3:
        return False
    flat = unrolled(structure, points)
    centred = flat - flat.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    along = centred @ vt[0]
    length = float(along.max() - along.min())
    rms = float(singular[1] / math.sqrt(len(points)))
    from_level = math.degrees(math.atan2(abs(vt[0, 1]), abs(vt[0, 0])))
    aligned = min(from_level, 90.0 - from_level) <= limits.max_angle_deg
    return length >= limits.min_length_m and rms <= limits.max_rms_m and aligned


def _probes(points: np.ndarray, probe_m: float, structure: StructureSpec | None = None,
            edge_band_m: float = 0.0) -> np.ndarray:
    """(k, 3) points ``probe_m`` and twice that beyond each end of the line, along its end directions; none
    beyond an end within ``edge_band_m`` of a box's vertical edge (:attr:`JointFilter.edge_band_m`)."""
    out = []
    for end, inner in ((points[0], points[min(len(points) - 1, max(1, len(points) // 10))]),
                       (points[-1], points[max(0, len(points) - 1 - max(1, len(points) // 10))])):
        if isinstance(structure, BoxSpec) and edge_band_m > 0 and edge_distance_m(structure, end)[0] < edge_band_m:
            continue
        direction = end - inner
        norm = float(np.linalg.norm(direction))
        if norm <= 0:
            continue
        direction /= norm
        out += [end + probe_m * direction, end + 2.0 * probe_m * direction]
    return np.array(out).reshape(-1, 3)


def ends_in_view(points: np.ndarray, views: dict[str, PosedCamera], caster: MeshCaster,
                 limits: JointFilter, structure: StructureSpec | None = None,
                 lines: dict[str, ImageLines] | None = None) -> bool:
    """True when some camera sees the surface just beyond an end of the line: it stops inside the imaged
    surface, which a joint does not.

    Beyond each end the line is extended straight (a level line on a round tower bends by under a
    millimetre over the probes' few centimetres) ``probe_m`` and twice that; a probe counts as seen
    when it falls in a camera's frame and that camera's ray towards it meets the mesh, not grazing,
    within ``surface_tolerance_m`` of it. Beyond a pier's corner the probes hang in the air and the
    rays pass them (a joint running round the corner runs through); beyond the last image a joint
    goes on unseen; at a box's edge it turns the corner (``structure``, ``limits.edge_band_m``). Where a
    probe falls on a line that camera's segmentation cut out (``lines``, by view name), the line runs on
    there: no end. A probe within ``limits.frame_margin_px`` of the frame's edge is not seen.
    """
    if limits.probe_m <= 0 or len(points) < 2:
        return False
    probes = _probes(np.asarray(points, dtype=float), limits.probe_m, structure, limits.edge_band_m)
    for name, view in views.items():
        xy, inside = view.in_frame(probes, limits.frame_margin_px)
        if lines is not None and name in lines:
            inside[inside] &= ~lines[name].cover(xy[inside])
        if not inside.any():
            continue
        offsets = probes[inside] - view.centre
        ranges = np.linalg.norm(offsets, axis=1)
        hits = caster.cast(view.centre, offsets / ranges[:, None])
        if np.any(hits.ok & (np.abs(hits.distances - ranges) <= limits.surface_tolerance_m)):
            return True
    return False
