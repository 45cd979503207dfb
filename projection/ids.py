"""Crack ids that say where a crack is and stay with it across reruns and inspections (issue 21).

An id is ``C-<where>-<band>-<nn>``:

* ``<where>``: on a box pier the face's initial (``N``, ``E``, ``S``, ``W``: ``geometry.structures.FACES``);
  on a round structure (or none) the 45-degree compass sector of the crack's azimuth (``N`` is 337.5 to
  22.5 degrees, then ``NE``, ``E``, ``SE``, ``S``, ``SW``, ``W``, ``NW``);
* ``<band>``: the whole metres of its height, three digits (``012``: 12 to 13 m above the base; below the
  base is ``000``);
* ``<nn>``: an ordinal within that face or sector and band, two digits or more.

Both are taken at the middle of the crack's main polyline (its ``location``). Cracks that get a new id in one
location are numbered by height, then azimuth (``u_m`` on a box face), then length, so the numbering follows
the geometry, never the order of images or pieces; the ordinals continue past the highest one any earlier
document used there, and no id of an earlier document is given to another crack. The ids of cracks not found
again are carried on in ``cracks.json``'s ``retired_ids``, so that they are not given out a rerun later.

Before ids are given, the new cracks are matched to the earlier documents' cracks by 3-D overlap: each crack
(main polyline and branches) is resampled every ``MATCH_SPACING_M`` and the share of one's points within the
tolerance of the other's is taken both ways. A pair whose smaller share reaches the minimum overlap is a
match; matches are taken greedily, the best first, one to one. First against the ``cracks.json`` the run
replaces (``review.yaml`` names its ids), then, for the cracks left, against a previous inspection's. A
matched crack keeps the earlier id, old-style ids (``C001``) included, and records ``id_match`` (not when a rerun
found it unchanged).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from geometry.polylines import resample

MATCH_SPACING_M = 0.005
"""Spacing of the points the overlap of two cracks is counted on (a quarter of the default tolerance)."""
UNCHANGED_OVERLAP = 0.95
"""A matched crack whose smaller overlap share is below this, or whose length changed by more than the
tolerance, has changed its geometry: a review decision on it is flagged (``id_match.geometry_changed``)."""
COMPASS_SECTORS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
"""The sectors of a round structure, 45 degrees each, centred on their compass direction."""
LOCATION_ID = re.compile(r"^C-(?P<where>[A-Z]{1,2})-(?P<band>\d{3,})-(?P<ordinal>\d{2,})$")
"""An id of this scheme; ids of other forms (``C001``, before it) are kept where matched but not parsed."""
RERUN, PREVIOUS_INSPECTION = "rerun", "previous inspection"
"""``id_match.source``: the ``cracks.json`` the run replaced, or the job's ``report.previous``."""


@dataclass(frozen=True)
class EarlierCracks:
    """An earlier ``cracks.json``'s cracks, and which it is (``RERUN`` or ``PREVIOUS_INSPECTION``)."""

    source: str
    cracks: list[dict[str, Any]]
    retired_ids: tuple[str, ...] = ()
    """Its ``retired_ids``: ids of cracks not found again by it or before it, never given again."""


def location_prefix(location: dict[str, Any]) -> str:
    """``C-<where>-<band>`` of a crack's ``location`` (face or compass sector, whole metres of height)."""
    if "face" in location:
        where = str(location["face"])[0].upper()
    else:
        where = COMPASS_SECTORS[int(math.floor((float(location["azimuth_deg"]) % 360.0 + 22.5) / 45.0)) % 8]
    band = max(0, int(math.floor(float(location["height_m"]))))
    return f"C-{where}-{band:03d}"


def _points(crack: dict[str, Any]) -> np.ndarray:
    """The crack's main polyline and branches resampled every ``MATCH_SPACING_M`` (so long and short
    segments weigh by their length, not their vertex count)."""
    parts = []
    for part in [crack, *crack.get("branches", [])]:
        points = np.asarray(part["polyline_m"], dtype=float).reshape(-1, 3)
        parts.append(resample(points, np.zeros(len(points)), MATCH_SPACING_M)[0])
    return np.vstack(parts)


def overlap_shares(a: np.ndarray, b: np.ndarray, tolerance_m: float) -> tuple[float, float]:
    """(share of ``a``'s points within ``tolerance_m`` of ``b``'s, and of ``b``'s within it of ``a``'s)."""
    a_near = cKDTree(b).query(a, distance_upper_bound=tolerance_m)[0] <= tolerance_m
    b_near = cKDTree(a).query(b, distance_upper_bound=tolerance_m)[0] <= tolerance_m
    return float(a_near.mean()), float(b_near.mean())


def _geometry_key(crack: dict[str, Any]) -> tuple[float, ...]:
    """Where a crack is, as numbers: the order new ids are given in (height, across, length, first point)."""
    location = crack["location"]
    across = float(location.get("u_m", location.get("azimuth_deg", 0.0)))
    return (float(location["height_m"]), across, float(crack["length_mm"]),
            *(float(v) for v in crack["polyline_m"][0]))


def _match(cracks: list[dict[str, Any]], points: list[np.ndarray], free: list[int], earlier: list[dict[str, Any]],
           taken_ids: set[str], tolerance_m: float, min_overlap: float) -> dict[int, tuple[dict[str, Any], float]]:
    """The one-to-one matches, best first, of the ``free`` cracks to ``earlier`` ones whose id no crack holds:
    {crack index: (earlier crack, overlap)}."""
    earlier = [crack for crack in earlier if str(crack["id"]) not in taken_ids]
    earlier_points = [_points(crack) for crack in earlier]
    candidates = []
    for i in free:
        low, high = points[i].min(axis=0) - tolerance_m, points[i].max(axis=0) + tolerance_m
        for j, other in enumerate(earlier_points):
            if np.any(other.max(axis=0) < low) or np.any(other.min(axis=0) > high):
                continue  # boxes apart by more than the tolerance: no point of one is near the other
            shares = overlap_shares(points[i], other, tolerance_m)
            if min(shares) >= min_overlap:
                # Ties broken by the earlier id and the crack's place, not by list order.
                candidates.append((-min(shares), -max(shares), str(earlier[j]["id"]), _geometry_key(cracks[i]), i, j))
    matches: dict[int, tuple[dict[str, Any], float]] = {}
    used: set[int] = set()
    for negative_overlap, _, _, _, i, j in sorted(candidates):
        if i not in matches and j not in used:
            matches[i] = (earlier[j], -negative_overlap)
            used.add(j)
    return matches


def _highest_ordinals(ids: Iterable[str]) -> dict[str, int]:
    """The highest ordinal of every location among ids of this scheme."""
    highest: dict[str, int] = {}
    for crack_id in ids:
        parsed = LOCATION_ID.match(crack_id)
        if parsed:
            prefix = f"C-{parsed['where']}-{parsed['band']}"
            highest[prefix] = max(highest.get(prefix, 0), int(parsed["ordinal"]))
    return highest


def assign_ids(cracks: list[dict[str, Any]], earlier: list[EarlierCracks], tolerance_mm: float,
               min_overlap: float) -> list[str]:
    """Set every crack's ``id`` (and ``id_match`` where it kept an earlier crack's id), in place; return the
    retired ids (``cracks.json`` ``retired_ids``): the earlier documents' ids, and their retired ones, that no
    crack holds now, sorted.

    ``earlier``: the documents to keep ids from, in order of precedence (the replaced ``cracks.json``, then a
    previous inspection's); ``tolerance_mm``: how near a point of one crack must lie to the other's to
    overlap; ``min_overlap``: the share of each crack's points that must overlap the other for a match.
    """
    tolerance_m = tolerance_mm / 1000.0
    points = [_points(crack) for crack in cracks]
    earlier_ids = {str(crack["id"]) for document in earlier for crack in document.cracks}
    earlier_ids |= {str(crack_id) for document in earlier for crack_id in document.retired_ids}
    held: dict[int, str] = {}
    named_before: set[str] = set()
    for document in earlier:
        free = [i for i in range(len(cracks)) if i not in held]
        # An id a document of higher precedence gave to a crack is that crack's, found again or not (review.yaml
        # may name it): a later document's crack of the same id (old-style ids repeat) does not hand it on.
        for i, (match, overlap) in _match(cracks, points, free, document.cracks, named_before | set(held.values()),
                                          tolerance_m, min_overlap).items():
            held[i] = str(match["id"])
            length_change_mm = float(cracks[i]["length_mm"]) - float(match["length_mm"])
            changed = bool(overlap < UNCHANGED_OVERLAP or abs(length_change_mm) > tolerance_mm)
            # A rerun that finds a crack unchanged writes what a first run writes (a resumed run's cracks.json is
            # the uninterrupted run's, byte for byte); a changed crack, or one kept from an inspection, says so.
            if changed or document.source != RERUN:
                cracks[i]["id_match"] = {"source": document.source, "overlap": round(overlap, 3),
                                         "length_change_mm": round(length_change_mm, 1), "geometry_changed": changed}
        named_before |= {str(crack["id"]) for crack in document.cracks}
    next_ordinal = _highest_ordinals(earlier_ids | set(held.values()))
    new = sorted((i for i in range(len(cracks)) if i not in held), key=lambda i: _geometry_key(cracks[i]))
    for i in new:
        prefix = location_prefix(cracks[i]["location"])
        next_ordinal[prefix] = next_ordinal.get(prefix, 0) + 1
        held[i] = f"{prefix}-{next_ordinal[prefix]:02d}"
    for i, crack in enumerate(cracks):
        crack["id"] = held[i]
    return sorted(earlier_ids - set(held.values()))
