"""A pair's cracks from the left image's skeleton segments: segments that meet at a junction are one crack,
and so are segments in line across a gap the segmentation left.

A crack thinner than about two pixels is found in stretches: the network's cells, the Otsu mask and the
pixel filter each lose the faintest stretches, and the skeleton breaks there. Such pieces are one crack
when their ends face each other across a gap shorter than ``gap_gsd`` ground pixels, each end within
``link_gsd`` of the other's forward cone (:func:`geometry.gaps.facing`) — the flight pipeline's rule for
placed pieces (``projection``'s ``gap_gsd``, ``link_gsd`` and ``GAP_CONE_DEG``), in the same units
because the same segmenter breaks the same cracks over the same number of pixels. Joined pieces form a
strand: its length counts the bridges (the crack runs on through the gap), its widths and area do not (no
profile measured them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from core.models import Strict
from geometry.gaps import end_tangent, facing
from geometry.polylines import arc_length
from segmentation.skeleton import Segment


class GapRule(Strict):
    """When two skeleton pieces are one crack across a gap (see the module's doc)."""

    gap_gsd: Annotated[float, Field(gt=0)] = 100.0
    """The longest gap, in ground pixels (GSD)."""
    link_gsd: Annotated[float, Field(ge=0)] = 6.0
    """How far an end may lie off the other's cone, in ground pixels."""
    cone_deg: Annotated[float, Field(gt=0, lt=90)] = 30.0
    """Half-angle of an end's forward cone."""


@dataclass
class MeasuredPath:
    """One skeleton segment measured in 3-D."""

    polyline_m: np.ndarray
    widths_mm: np.ndarray
    """At each polyline point, interpolated along the path from the width pairs."""
    polyline_px: np.ndarray
    """The smoothed skeleton in the left image, COLMAP's pixel convention."""
    gsd_mm: np.ndarray
    """mm per pixel at each point (depth over focal length)."""
    has_widths: bool

    def reversed(self) -> MeasuredPath:
        """The same path from its other end."""
        return MeasuredPath(self.polyline_m[::-1], self.widths_mm[::-1], self.polyline_px[::-1], self.gsd_mm[::-1],
                            self.has_widths)

    @property
    def length_mm(self) -> float:
        """Length along the path, mm."""
        return float(arc_length(self.polyline_m)[-1]) * 1000.0


@dataclass
class Strand:
    """Measured segments of one crack in line across the segmentation's gaps, each oriented along the strand."""

    pieces: list[MeasuredPath]

    def _joined(self, field: str) -> np.ndarray:
        """One of the pieces' per-point arrays, end to end."""
        return np.concatenate([getattr(piece, field) for piece in self.pieces])

    @property
    def polyline_m(self) -> np.ndarray:
        """The pieces' points end to end: a bridge is the straight step from one piece's end to the next's start."""
        return self._joined("polyline_m")

    @property
    def widths_mm(self) -> np.ndarray:
        """The pieces' widths at their points, end to end (none on a bridge: it is a step, not a point)."""
        return self._joined("widths_mm")

    @property
    def polyline_px(self) -> np.ndarray:
        """The pieces' skeletons in the left image, end to end."""
        return self._joined("polyline_px")

    @property
    def bridged_mm(self) -> float:
        """Length of the bridges across the gaps between the pieces, mm."""
        return float(sum(np.linalg.norm(b.polyline_m[0] - a.polyline_m[-1])
                         for a, b in zip(self.pieces[:-1], self.pieces[1:], strict=True))) * 1000.0

    @property
    def length_mm(self) -> float:
        """Length along the pieces and across the bridges, mm."""
        return sum(piece.length_mm for piece in self.pieces) + self.bridged_mm


class _Groups:
    """Union-find over indices."""

    def __init__(self, count: int) -> None:
        self.parent = list(range(count))

    def root(self, i: int) -> int:
        """The representative of ``i``'s group (paths halved on the way)."""
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def join(self, i: int, j: int) -> None:
        """Put the groups of ``i`` and ``j`` together."""
        self.parent[self.root(i)] = self.root(j)


def _junction_groups(segments: list[Segment]) -> _Groups:
    """Segments that meet (an end within 2 px of another's end: they share a junction) in one group."""
    groups = _Groups(len(segments))
    ends = [np.array([s.pixels[0], s.pixels[-1]], dtype=float) for s in segments]
    for i in range(len(segments)):
        for j in range(i + 1, len(segments)):
            if np.min(np.linalg.norm(ends[i][:, None] - ends[j][None], axis=2)) <= 2.0:
                groups.join(i, j)
    return groups


End = tuple[int, bool]
"""A segment's end: (segment index, at its start)."""


def gap_links(segments: list[Segment], paths: list[MeasuredPath], groups: _Groups, rule: GapRule) -> dict[End, End]:
    """Free segment ends (not at a junction) joined across a gap by ``rule``, both ways: shortest gaps first,
    each end at most once, never two ends of one group (so that the links form chains, not loops).
    ``groups`` is updated with the joins."""
    ends: list[tuple[End, np.ndarray, np.ndarray, float]] = []  # (end, point m, outward tangent, gsd mm)
    for index, (segment, path) in enumerate(zip(segments, paths, strict=True)):
        gsd_mm = float(np.median(path.gsd_mm))
        for at_start, free in ((True, segment.start_is_end), (False, segment.stop_is_end)):
            tangent = end_tangent(path.polyline_m, at_start, rule.gap_gsd * gsd_mm / 1000.0) if free else None
            if tangent is not None:
                ends.append(((index, at_start), path.polyline_m[0 if at_start else -1], tangent, gsd_mm))
    if len(ends) < 2:
        return {}
    reach_m = rule.gap_gsd * max(gsd for *_, gsd in ends) / 1000.0
    candidates = []
    for a, b in cKDTree(np.array([point for _, point, _, _ in ends])).query_pairs(reach_m):
        (end_a, point_a, out_a, gsd_a), (end_b, point_b, out_b, gsd_b) = ends[a], ends[b]
        gsd_m = (gsd_a + gsd_b) / 2000.0
        gap = float(np.linalg.norm(point_b - point_a))
        if (end_a[0] != end_b[0] and gap <= rule.gap_gsd * gsd_m
                and facing(point_a, out_a, point_b, out_b, rule.cone_deg, rule.link_gsd * gsd_m)):
            candidates.append((gap, end_a, end_b))
    links: dict[End, End] = {}
    for _, end_a, end_b in sorted(candidates):
        if end_a in links or end_b in links or groups.root(end_a[0]) == groups.root(end_b[0]):
            continue
        links[end_a], links[end_b] = end_b, end_a
        groups.join(end_a[0], end_b[0])
    return links


def _strands(members: list[int], paths: list[MeasuredPath], links: dict[End, End]) -> list[Strand]:
    """The group's segments chained along their gap links: each chain from a segment end without a link."""
    strands, done = [], set()
    starts = [(i, at_start) for i in members for at_start in (True, False) if (i, at_start) not in links]
    for index, at_start in starts:
        if index in done:
            continue
        pieces = []
        while True:
            done.add(index)
            pieces.append(paths[index] if at_start else paths[index].reversed())
            onward = links.get((index, not at_start))  # the piece's far end
            if onward is None:
                break
            index, at_start = onward
        strands.append(Strand(pieces))
    return sorted(strands, key=lambda s: -s.length_mm)


def crack_strands(segments: list[Segment], paths: list[MeasuredPath], rule: GapRule | None) -> list[list[Strand]]:
    """The cracks of the segments measured as ``paths``: each a list of strands, longest first (the crack's main
    path, the rest its branches), the cracks longest first. ``rule`` None joins at junctions only."""
    groups = _junction_groups(segments)
    links = gap_links(segments, paths, groups, rule) if rule is not None else {}
    members: dict[int, list[int]] = {}
    for i in range(len(segments)):
        members.setdefault(groups.root(i), []).append(i)
    cracks = [_strands(group, paths, links) for group in members.values()]
    return sorted(cracks, key=lambda strands: -sum(s.length_mm for s in strands))
