"""Polyline ends that face each other across a gap, in any dimension. Pure numpy, no I/O.

A crack that the segmentation broke (a stretch thinner than it resolves, a shadow) goes on along its
own direction: two pieces are one crack across a gap when each end lies in the other's forward cone.
The cone is blunted by a link distance, because across a gap of a few pixels a sideways offset of a
pixel or two (a meander, a tangent fitted to a short piece) is tens of degrees; parallel cracks side by
side stay apart, their ends off each other's cone by about their spacing.

The rule ``projection.merge`` applies to the pieces placed on the mesh and ``stereo.strands`` to a pair's
skeleton pieces.
"""

from __future__ import annotations

import numpy as np


def cone_distance(offset: np.ndarray, axis: np.ndarray, half_angle_deg: float) -> float:
    """Distance from the point ``offset`` (relative to the apex) to the solid cone about unit ``axis``.

    0 inside the cone; else the distance to its surface, or to its apex for a point behind it.
    In the plane of the axis and the point (along a, across l) the cone's edge is the ray at
    the half angle t, so the distance is l cos t - a sin t where that ray's foot is past the apex.
    """
    t = np.radians(half_angle_deg)
    along = float(np.dot(offset, axis))
    lateral = float(np.sqrt(max(float(np.dot(offset, offset)) - along * along, 0.0)))
    if lateral * np.cos(t) <= along * np.sin(t):
        return 0.0
    if along * np.cos(t) + lateral * np.sin(t) <= 0.0:
        return float(np.linalg.norm(offset))
    return lateral * float(np.cos(t)) - along * float(np.sin(t))


def end_tangent(points: np.ndarray, at_start: bool, reach: float) -> np.ndarray | None:
    """Outward unit tangent at one end of the polyline ``points`` (n, d): the principal direction of its
    points within ``reach`` of that end (the end's own step for fewer than three), pointing away from them;
    None for a polyline of no length there."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return None
    end = points[0] if at_start else points[-1]
    near = points[np.linalg.norm(points - end, axis=1) <= reach]
    outward = end - near.mean(axis=0)
    if not np.linalg.norm(outward) > 0:
        return None
    tangent = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)[2][0] if len(near) >= 3 else outward
    tangent = tangent / np.linalg.norm(tangent)
    return tangent if np.dot(tangent, outward) >= 0 else -tangent


def facing(end_a: np.ndarray, out_a: np.ndarray, end_b: np.ndarray, out_b: np.ndarray, half_angle_deg: float,
           link: float) -> bool:
    """Whether two ends (points with outward unit tangents) face each other: each within ``link`` of the
    other's forward cone of ``half_angle_deg``."""
    gap = np.asarray(end_b, dtype=float) - np.asarray(end_a, dtype=float)
    return (cone_distance(gap, out_a, half_angle_deg) <= link
            and cone_distance(-gap, out_b, half_angle_deg) <= link)
