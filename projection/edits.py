"""The inspector's edits of cracks.json (``review.yaml``'s ``edits``): merge two cracks, split one at a point.

Every record an edit makes is measured anew by :func:`projection.measure.crack_record`, as the
projection stage measures its own, from a :class:`projection.merge.MergedCrack` rebuilt from the
records (the report measures nothing itself). A merge joins the two main polylines at their
nearest ends (``merge._bridged``, as ``join_collinear`` does): the joining segment is a bridge, part
of the length but not of the widths. A split cuts the main polyline at the point of it nearest
``at_m``, each half keeping the branches that start nearer to it; which image saw which half is not
in cracks.json, so both halves keep the crack's images, segments and ``seen_in``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from core.errors import UserError
from geometry.polylines import arc_length
from projection.measure import StructureSpec, calibrated_width_error, crack_record
from projection.merge import MergedCrack, _bridged

MAX_SPLIT_DISTANCE_M = 0.5
"""A split point farther than this from the crack's main polyline is a mistake (another crack, a typo)."""
MIN_PIECE_M = 0.001
"""A split must leave both pieces at least this long: a cut at an end splits nothing off."""
_SNAP_M = 1e-6
"""A cut this close to a vertex cuts at the vertex (the polylines are written to the micrometre)."""


class ReviewEditLike(Protocol):
    """One edit as ``reports.review.ReviewEdit`` gives it: ``merge`` two ids, or ``split`` one at ``at_m``."""

    merge: tuple[str, str] | None
    split: str | None
    at_m: tuple[float, float, float] | None

    def describe(self) -> str:
        """The edit in words, e.g. ``split C0006``."""


class ReviewSpecLike(Protocol):
    """What this module reads of ``reports.review.ReviewSpec``: the edits, in order."""

    edits: Sequence[ReviewEditLike]


def _bridges_of(record: dict[str, Any], main: np.ndarray) -> list[int]:
    """The main polyline's bridge segments, which cracks.json gives only as their total ``bridged_mm``.

    A bridge spans a gap longer than the merge's link distance, so it is among the polyline's longest
    segments: the longest ones whose lengths add up to ``bridged_mm`` (to the file's rounding).
    """
    bridged_mm = float(record.get("bridged_mm") or 0.0)
    if bridged_mm <= 0.0:
        return []
    lengths_mm = np.linalg.norm(np.diff(main, axis=0), axis=1) * 1000.0
    bridges, total = [], 0.0
    for segment in np.argsort(-lengths_mm, kind="stable"):
        if total >= bridged_mm - 0.01:
            break
        bridges.append(int(segment))
        total += float(lengths_mm[segment])
    return sorted(bridges)


def _width_spread_mm(record: dict[str, Any], gsd_mm: float) -> float:
    """The spread of the per-image widths that ``crack_record`` combined with the calibrated error in
    ``width_uncertainty_mm`` (in quadrature), recovered from the two (0 where the record has no uncertainty)."""
    uncertainty = record.get("width_uncertainty_mm")
    if uncertainty is None:
        return 0.0
    max_width = float(record["max_width_mm"])
    calibrated = calibrated_width_error(max_width / gsd_mm if gsd_mm > 0 else 0.0) * max_width
    return math.sqrt(max(float(uncertainty) ** 2 - calibrated ** 2, 0.0))


def merged_crack(record: dict[str, Any], gsd_mm: float) -> MergedCrack:
    """The :class:`MergedCrack` a cracks.json record was measured from, as far as the record keeps it."""
    main = np.asarray(record["polyline_m"], dtype=float)
    return MergedCrack(
        main=main, main_widths_mm=np.asarray(record["widths_mm"], dtype=float),
        branches=[(np.asarray(b["polyline_m"], dtype=float), np.asarray(b["widths_mm"], dtype=float))
                  for b in record.get("branches", [])],
        images=list(record.get("images", [])),
        pieces=[(str(s["image"]), int(s["segment"])) for s in record.get("segments", [])],
        width_spread_mm=_width_spread_mm(record, gsd_mm), bridges=_bridges_of(record, main))


def _nearest_on_polyline(points: np.ndarray, target: np.ndarray) -> tuple[int, float, float]:
    """(segment k, fraction t along it, distance in m) of the point of a polyline nearest ``target``."""
    starts, steps = points[:-1], np.diff(points, axis=0)
    squared = np.einsum("ij,ij->i", steps, steps)
    fractions = np.clip(np.einsum("ij,ij->i", target - starts, steps) / np.where(squared > 0, squared, 1.0), 0, 1)
    distances = np.linalg.norm(starts + fractions[:, None] * steps - target, axis=1)
    segment = int(np.argmin(distances))
    return segment, float(fractions[segment]), float(distances[segment])


def _merge(first: dict[str, Any], second: dict[str, Any], gsd_mm: float) -> MergedCrack:
    """One crack of two, joined at their nearest main-polyline ends across a bridge."""
    crack_a, crack_b = merged_crack(first, gsd_mm), merged_crack(second, gsd_mm)
    ends = [(end_a, end_b) for end_a in (0, 1) for end_b in (0, 1)]
    end_a, end_b = min(ends, key=lambda e: float(np.linalg.norm(crack_a.main[-e[0]] - crack_b.main[-e[1]])))
    return _bridged(crack_a, end_a, crack_b, end_b)


def _split(record: dict[str, Any], at_m: np.ndarray, gsd_mm: float) -> tuple[MergedCrack, MergedCrack]:
    """The two halves of a crack cut at the point of its main polyline nearest ``at_m``."""
    crack = merged_crack(record, gsd_mm)
    main, widths, bridges = crack.main, crack.main_widths_mm, crack.bridges
    segment, fraction, distance = _nearest_on_polyline(main, at_m)
    if distance > MAX_SPLIT_DISTANCE_M:
        raise UserError(f"at_m is {distance:.2f} m from the crack's polyline (at most {MAX_SPLIT_DISTANCE_M:g} m)")
    step = float(np.linalg.norm(main[segment + 1] - main[segment]))
    if fraction * step <= _SNAP_M:
        cut = segment
    elif (1.0 - fraction) * step <= _SNAP_M:
        cut = segment + 1
    else:  # a new vertex inside the segment, its width interpolated; a bridge cut in two is two bridges
        point = main[segment] + fraction * (main[segment + 1] - main[segment])
        width = widths[segment] + fraction * (widths[segment + 1] - widths[segment])
        main = np.insert(main, segment + 1, point, axis=0)
        widths = np.insert(widths, segment + 1, width)
        bridges = [k if k < segment else k + 1 for k in bridges] + ([segment] if segment in bridges else [])
        cut = segment + 1
    halves = [(main[:cut + 1], widths[:cut + 1], sorted(k for k in bridges if k < cut)),
              (main[cut:], widths[cut:], sorted(k - cut for k in bridges if k >= cut))]
    if min(arc_length(points)[-1] for points, _, _ in halves) < MIN_PIECE_M:
        raise UserError(f"at_m is at an end of the crack: a piece would be shorter than {MIN_PIECE_M * 1000:g} mm")
    # Each branch goes with the half its first point is nearer to.
    nearer_first = [_nearest_on_polyline(halves[0][0], branch[0])[2] <= _nearest_on_polyline(halves[1][0], branch[0])[2]
                    for branch, _ in crack.branches]
    return tuple(MergedCrack(main=points, main_widths_mm=half_widths,
                             branches=[b for b, first in zip(crack.branches, nearer_first, strict=True)
                                       if first == (number == 0)],
                             images=crack.images, pieces=crack.pieces, width_spread_mm=crack.width_spread_mm,
                             bridges=half_bridges)
                 for number, (points, half_widths, half_bridges) in enumerate(halves))


def apply_review_edits(cracks_doc: dict[str, Any], review_spec: ReviewSpecLike,
                       structure: StructureSpec | None) -> dict[str, Any]:
    """The cracks document with ``review_spec.edits`` applied in order, each naming ids as they stand then.

    A merge keeps the first id and lists ``merged_from``; a split makes ``<id>.1`` (from the polyline's
    first point) and ``<id>.2``, each listing ``split_from``. New records are measured at the document's
    ``gsd_mm`` and ``width_floor_mm`` and keep their cracks' ``seen_in``; the others are left as they are.
    An id that is not there, a split point off the crack or at its end, is a :class:`UserError`
    ``review.yaml: <edit>: <problem>`` (``reports.inputs.load_inputs`` puts the file's path and line in front).
    """
    if not review_spec.edits:
        return cracks_doc
    if cracks_doc.get("gsd_mm") is None:
        raise UserError("cracks.json has no gsd_mm: the review's edits cannot be measured")
    gsd_mm = float(cracks_doc["gsd_mm"])
    floor_mm = cracks_doc.get("width_floor_mm")
    floor_mm = None if floor_mm is None else float(floor_mm)
    cracks = list(cracks_doc["cracks"])
    for edit in review_spec.edits:
        ids = [str(c["id"]) for c in cracks]
        named = edit.merge if edit.merge is not None else (str(edit.split),)
        for crack_id in named:
            if crack_id not in ids:
                raise UserError(f"review.yaml: {edit.describe()}: no crack {crack_id!r} at this edit (ids after the "
                                f"edits before it)")
        at = ids.index(named[0])
        try:
            if edit.merge is not None:
                first, second = cracks[at], cracks[ids.index(named[1])]
                record = crack_record(named[0], _merge(first, second, gsd_mm), structure, gsd_mm,
                                      sorted({*first.get("seen_in", []), *second.get("seen_in", [])}), floor_mm)
                new = [{**record, "merged_from": list(named)}]
            else:
                halves = _split(cracks[at], np.asarray(edit.at_m, dtype=float), gsd_mm)
                new = []
                for number, half in enumerate(halves, start=1):
                    piece_id = f"{named[0]}.{number}"
                    if piece_id in ids:
                        raise UserError(f"the piece's id {piece_id!r} is already a crack's")
                    new.append({**crack_record(piece_id, half, structure, gsd_mm,
                                               list(cracks[at].get("seen_in", [])), floor_mm),
                                "split_from": named[0]})
        except UserError as err:
            raise UserError(f"review.yaml: {edit.describe()}: {err}") from err
        # The new records take the first named crack's place; the other named one goes.
        cracks = [record for c in cracks for record in (new if str(c["id"]) == named[0] else
                                                         [] if str(c["id"]) in named else [c])]
    return {**cracks_doc, "cracks": cracks}
