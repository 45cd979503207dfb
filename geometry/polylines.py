"""Polylines in any dimension: arc length, and resampling along it. Pure numpy, no I/O."""

from __future__ import annotations

import math

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """(n,) length along the polyline ``points`` (n, d) at each of its points, from 0 at the first."""
    points = np.asarray(points, dtype=float)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def resample(points: np.ndarray, values: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` along the polyline ``points`` (n, d), both ends kept, and ``values`` (n,)
    interpolated linearly along it; a polyline of no length (one point, or all at one place) as it is."""
    points, values = np.asarray(points, dtype=float), np.asarray(values, dtype=float)
    arc = arc_length(points)
    if arc[-1] == 0:
        return points, values
    stations = np.linspace(0.0, arc[-1], max(2, math.ceil(arc[-1] / spacing) + 1))
    resampled = np.stack([np.interp(stations, arc, points[:, k]) for k in range(points.shape[1])], axis=1)
    return resampled, np.interp(stations, arc, values)
