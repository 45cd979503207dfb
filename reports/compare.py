"""Comparison with a previous inspection's cracks.json: new, grown, unchanged, not found again.

Cracks are paired by id first: the projection gives a crack it matched to the previous
inspection's that crack's id (``projection.ids``), so a crack and its earlier self share it.
The rest (a previous inspection from before those ids, a crack the projection did not match)
are paired by where they are on the surface: the distance of a pair is the median, over the
shorter crack's polyline points, of the distance to the other crack's polyline (so a crack
that grew at one end still pairs with its earlier self). Pairs closer than ``distance_m`` are
taken greedily, closest first, one to one. A paired crack has *grown*
when its length grew by more than ``max(length_mm, length_rel x previous length)`` or its
maximum width by more than ``max(width_mm, 2 sqrt(u_now^2 + u_before^2))`` — twice the
combined width uncertainty, so measurement noise alone does not read as growth; otherwise it
is *unchanged* (the table prints the differences either way). The numbers compared are the
ones both inspections reported; nothing is re-measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

NEW, GROWN, UNCHANGED, NOT_FOUND = "new", "grown", "unchanged", "not found again"
STATUSES = (NEW, GROWN, UNCHANGED, NOT_FOUND)


@dataclass(frozen=True)
class Tolerances:
    """How close two cracks must be to pair, and how much change counts as growth."""

    distance_m: float = 0.05
    length_mm: float = 20.0
    length_rel: float = 0.05
    width_mm: float = 0.05


@dataclass(frozen=True)
class Change:
    """One row of the comparison: the current and/or the previous crack and the verdict."""

    status: str
    current: dict[str, Any] | None
    previous: dict[str, Any] | None
    distance_m: float | None = None

    @property
    def length_change_mm(self) -> float | None:
        """Current minus previous length, for a pair."""
        if self.current is None or self.previous is None:
            return None
        return float(self.current["length_mm"]) - float(self.previous["length_mm"])

    @property
    def width_change_mm(self) -> float | None:
        """Current minus previous maximum width, for a pair."""
        if self.current is None or self.previous is None:
            return None
        return float(self.current["max_width_mm"]) - float(self.previous["max_width_mm"])


def _points(crack: dict[str, Any]) -> np.ndarray:
    parts = [crack, *crack.get("branches", [])]
    return np.vstack([np.asarray(p["polyline_m"], dtype=float) for p in parts])


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """Median distance from the points of the shorter polyline to the nearest point of the other.

    Polyline vertices are densified to ~1 cm first, so sparse vertices do not overstate it.
    """
    a, b = _densify(a), _densify(b)
    short, long_ = (a, b) if len(a) <= len(b) else (b, a)
    return float(np.median(cKDTree(long_).query(short)[0]))


def _densify(points: np.ndarray, step_m: float = 0.01) -> np.ndarray:
    pieces = [points[:1]]
    for p, q in zip(points[:-1], points[1:], strict=True):
        n = max(1, math.ceil(float(np.linalg.norm(q - p)) / step_m))
        pieces.append(p + (q - p) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(pieces)


def _grown(now: dict[str, Any], before: dict[str, Any], tol: Tolerances) -> bool:
    length_limit = max(tol.length_mm, tol.length_rel * float(before["length_mm"]))
    u_now, u_before = (float(c.get("width_uncertainty_mm") or 0.0) for c in (now, before))
    width_limit = max(tol.width_mm, 2.0 * math.hypot(u_now, u_before))
    return (float(now["length_mm"]) - float(before["length_mm"]) > length_limit
            or float(now["max_width_mm"]) - float(before["max_width_mm"]) > width_limit)


def compare(current: list[dict[str, Any]], previous: list[dict[str, Any]],
            tolerances: Tolerances = Tolerances()) -> list[Change]:
    """Classify every current and previous crack; rows in current order, then the ones not found again."""
    now_points = [_points(c) for c in current]
    before_points = [_points(c) for c in previous]
    previous_by_id = {str(c["id"]): j for j, c in enumerate(previous) if c.get("id") is not None}
    pairs: dict[int, tuple[int, float]] = {}
    for i, crack in enumerate(current):
        j = previous_by_id.get(str(crack.get("id")))
        if j is not None:
            pairs[i] = (j, _distance(now_points[i], before_points[j]))
    taken = {j for j, _ in pairs.values()}
    candidates = []
    if now_points and before_points:
        # Prefilter by bounding boxes grown by the tolerance: a 500 x 500 comparison stays cheap.
        now_lo = np.array([p.min(axis=0) for p in now_points]) - tolerances.distance_m
        now_hi = np.array([p.max(axis=0) for p in now_points]) + tolerances.distance_m
        before_lo = np.array([p.min(axis=0) for p in before_points])
        before_hi = np.array([p.max(axis=0) for p in before_points])
        overlap = np.all((now_lo[:, None] <= before_hi[None]) & (before_lo[None] <= now_hi[:, None]), axis=2)
        for i, j in zip(*np.nonzero(overlap), strict=True):
            if i in pairs or j in taken:
                continue
            d = _distance(now_points[i], before_points[j])
            if d <= tolerances.distance_m:
                candidates.append((d, int(i), int(j)))
    for d, i, j in sorted(candidates):
        if i not in pairs and j not in taken:
            pairs[i] = (j, d)
            taken.add(j)
    rows = []
    for i, crack in enumerate(current):
        if i not in pairs:
            rows.append(Change(NEW, crack, None))
            continue
        j, d = pairs[i]
        status = GROWN if _grown(crack, previous[j], tolerances) else UNCHANGED
        rows.append(Change(status, crack, previous[j], d))
    rows.extend(Change(NOT_FOUND, None, crack) for j, crack in enumerate(previous) if j not in taken)
    return rows


def counts(changes: list[Change]) -> dict[str, int]:
    """How many rows of each status (every status present, zero or not)."""
    return {status: sum(1 for c in changes if c.status == status) for status in STATUSES}
