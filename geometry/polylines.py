"""Polylines in any dimension: arc length, resampling along it, the widest sustained stretch of a width profile.
Pure numpy, no I/O."""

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


SUSTAINED_RUN_GSD = 10.0
"""The shortest stretch of crack (in GSD) whose width may be a crack's maximum, for the flight and the pair
alike: ten pixels of crack are ten independent profiles in every image."""
SUSTAINED_HELD = 0.8
"""A stretch's width is the width it holds along this share of its length (its 20th percentile): one or two
profiles that fall short do not lower it, and a wide spot (a pore or a junction beside the crack, a stain, a
bad profile, a joint's darkness beside a hairline) must cover four fifths of the run to set it, where a
median lets a spot of half the run through. The pair route chose it on its development seeds (a 2-mm pore
3-6 GSD long beside a 0.76-mm crack set its max at 1.07 mm by the median); on the flight route's random
calibration scenes the median absolute error of the max fell from 0.30 to 0.20 with it."""


def sustained_max(widths: np.ndarray, spacing: float, run: float, held: float = SUSTAINED_HELD) -> float:
    """The width of the widest stretch ``run`` long of a path whose ``widths`` (n,) are sampled every
    ``spacing`` along it (issue 19: a crack's max width is never one sample): over every stretch, the width it
    holds along the share ``held`` of its length (its ``1 - held`` quantile), and the largest of those; the
    whole path's where it is no longer than the run, 0 for no samples."""
    widths = np.asarray(widths, dtype=float)
    if len(widths) == 0:
        return 0.0
    window = math.ceil(run / spacing - 1e-9) + 1  # samples spanning the run, both ends in
    quantile = 1.0 - held
    if len(widths) <= window:
        return float(np.quantile(widths, quantile))
    stretches = np.lib.stride_tricks.sliding_window_view(widths, window)[:: max(1, window // 20)]
    return float(np.quantile(stretches, quantile, axis=1).max())
