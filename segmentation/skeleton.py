"""Crack skeletons as ordered pixel paths (seed 000, "Extraction of crack edges and skeletons").

Zhang–Suen thinning (OpenCV contrib's ``ximgproc.thinning``), then a pixel graph with
8-adjacency, in which a diagonal link is dropped when the two pixels also meet through
a shared 4-neighbour — otherwise every staircase step forms a triangle and looks like
a junction. The graph splits at end points (degree 1) and junctions (degree ≥ 3) into
segments; spurs (an end point joined to a junction by a short path) are pruned, and
skeleton pixels near the image border are trimmed (seed 000: 20 px), where a crack cut
by the border bends its skeleton into the corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

_FOUR = ((-1, 0), (1, 0), (0, -1), (0, 1))
_DIAG = ((-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclass(frozen=True)
class Segment:
    """One skeleton path between two nodes (or a closed loop), pixels in order as (row, col)."""

    pixels: np.ndarray
    start_is_end: bool
    """The first pixel is a free end (degree 1), not a junction."""
    stop_is_end: bool
    """The last pixel is a free end."""

    @property
    def length_px(self) -> float:
        """Polyline length through the pixel centres."""
        return float(np.sum(np.hypot(*np.diff(self.pixels, axis=0).T))) if len(self.pixels) > 1 else 0.0


def thin(mask: np.ndarray) -> np.ndarray:
    """Zhang–Suen skeleton of a boolean mask (one pixel wide, 8-connected).

    Thinned component by component, each in its bounding box: a pixel's fate depends on its 8
    neighbours only, which are its own component's, so the skeleton is the whole mask's; on a
    20-MP frame with a few cracks, 0.01 s instead of 0.5.
    """
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    skeleton = np.zeros(mask.shape, bool)
    for k in range(1, count):
        x, y, width, height = stats[k, :4]
        box = (slice(max(y - 1, 0), y + height + 1), slice(max(x - 1, 0), x + width + 1))
        part = (labels[box] == k).astype(np.uint8) * 255
        skeleton[box] |= cv2.ximgproc.thinning(part, thinningType=cv2.ximgproc.THINNING_ZHANGSUEN) > 0
    return skeleton


def _graph(skel: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    """(pixel coordinates (n, 2), neighbour lists) of the skeleton graph described in the module docstring."""
    coords = np.argwhere(skel)
    index = np.full(skel.shape, -1, np.int64)
    index[coords[:, 0], coords[:, 1]] = np.arange(len(coords))
    padded = np.pad(index, 1, constant_values=-1)
    r, c = coords[:, 0] + 1, coords[:, 1] + 1
    neighbours: list[list[int]] = [[] for _ in range(len(coords))]
    for dr, dc in _FOUR + _DIAG:
        other = padded[r + dr, c + dc]
        ok = other >= 0
        if dr and dc:  # diagonal: only where no 4-path of length 2 joins the pair
            ok &= (padded[r + dr, c] < 0) & (padded[r, c + dc] < 0)
        for i, j in zip(np.nonzero(ok)[0], other[ok], strict=True):
            neighbours[i].append(int(j))
    return coords, neighbours


def trace(skel: np.ndarray) -> list[Segment]:
    """Split a skeleton into segments between end points and junctions; closed loops become one segment each."""
    coords, nbrs = _graph(skel)
    degree = np.array([len(n) for n in nbrs], np.int64)
    is_node = degree != 2
    seen_edges: set[tuple[int, int]] = set()
    segments: list[Segment] = []

    def walk(start: int, first: int) -> list[int]:
        path, prev, cur = [start, first], start, first
        seen_edges.update(((start, first), (first, start)))
        while not is_node[cur] and cur != start:
            nxt = next(j for j in nbrs[cur] if j != prev)
            seen_edges.update(((cur, nxt), (nxt, cur)))
            path.append(nxt)
            prev, cur = cur, nxt
        return path

    for i in np.nonzero(is_node)[0]:
        if degree[i] == 0:
            segments.append(Segment(coords[[i]], True, True))
        for j in nbrs[i]:
            if (i, j) not in seen_edges:
                path = walk(int(i), j)
                segments.append(Segment(coords[path], bool(degree[path[0]] == 1), bool(degree[path[-1]] == 1)))
    for i in range(len(coords)):  # what is left are loops of degree-2 pixels
        if not is_node[i] and (i, nbrs[i][0]) not in seen_edges:
            segments.append(Segment(coords[walk(i, nbrs[i][0])], False, False))
    return segments


#: Pixels along a path over which its direction at a junction is taken.
DIRECTION_REACH_PX = 8


def _junction_end(seg: Segment, at_start: bool) -> tuple[np.ndarray, np.ndarray]:
    """(junction pixel, unit direction leaving the junction along ``seg``) for the named end of a path."""
    pixels = seg.pixels if at_start else seg.pixels[::-1]
    step = pixels[min(DIRECTION_REACH_PX, len(pixels) - 1)] - pixels[0]
    return pixels[0], step / max(float(np.hypot(*step)), 1e-9)


def straight_on_spurs(segments: list[Segment]) -> set[int]:
    """Indices of the spurs that carry a crack on where it forks at its end: kept whatever their length.

    Where a single trunk meets two or more spurs (end-to-junction paths) at one junction,
    the crack went on along one of them: the one leaving most nearly straight on from the
    trunk. Pruned by length alone, the short true continuation of a crack whose mask broke
    just beyond the fork goes, and a longer side hook stays (the full-size pier's P1: 9 and
    17 px), which turns the crack's end aside and parts it from its own continuation.
    Junction pixels that touch are one junction; at a junction of spurs only (a fork
    left alone once its neighbours are pruned) the longest is the trunk.
    """
    ends: list[tuple[int, bool, np.ndarray, np.ndarray]] = []  # (segment, is spur, junction pixel, direction)
    for k, seg in enumerate(segments):
        if seg.start_is_end and seg.stop_is_end or len(seg.pixels) < 2:
            continue
        for at_start, is_end in ((True, seg.start_is_end), (False, seg.stop_is_end)):
            if not is_end:
                ends.append((k, seg.start_is_end != seg.stop_is_end, *_junction_end(seg, at_start)))
    if not ends:
        return set()
    pixels = np.array([pixel for _, _, pixel, _ in ends], float)
    touching = cKDTree(pixels).query_pairs(1.5, output_type="ndarray")  # 8-neighbours (or the same pixel)
    graph = coo_matrix((np.ones(len(touching)), (touching[:, 0], touching[:, 1])), shape=(len(ends),) * 2)
    node_of = connected_components(graph, directed=False)[1]
    at_node: dict[int, list[tuple[int, bool, np.ndarray]]] = {}
    for (k, is_spur, _, direction), node in zip(ends, node_of, strict=True):
        at_node.setdefault(int(node), []).append((k, is_spur, direction))
    keep = set()
    for arms in at_node.values():
        trunks = [a for a in arms if not a[1]]
        spurs = [a for a in arms if a[1]]
        if not trunks and len(spurs) >= 3:  # a lone fork: its longest path is the trunk
            spurs.sort(key=lambda a: segments[a[0]].length_px)
            trunks = [spurs.pop()]
        if len(trunks) == 1 and len(spurs) >= 2:
            incoming = -trunks[0][2]
            keep.add(max(spurs, key=lambda a: float(a[2] @ incoming))[0])
    return keep


def prune_spurs(
    skel: np.ndarray, min_spur_px: float, distance: np.ndarray | None = None, iterations: int = 3
) -> np.ndarray:
    """Remove spurs: end-to-junction segments shorter than ``min_spur_px`` or than the crack's width there.

    Thinning a crack with a rough edge grows side branches about as long as the local
    half-width; ``distance`` (the mask's distance transform) lets the threshold follow
    the width: a spur shorter than 2 × the distance at its junction is dropped. Seed 000
    prunes branches below a preset length; unlike it we keep long branches (a branched
    crack is one crack with branches in the contract), and where a crack forks at its end
    the straight-on spur stays (:func:`straight_on_spurs`).
    """
    skel = skel.copy()
    for _ in range(iterations):
        removed = False
        segments = trace(skel)
        keep = straight_on_spurs(segments)
        for k, seg in enumerate(segments):
            if seg.start_is_end == seg.stop_is_end or k in keep:  # isolated paths and junction-to-junction links stay
                continue
            junction = seg.pixels[-1] if seg.start_is_end else seg.pixels[0]
            limit = max(min_spur_px, 2.0 * distance[tuple(junction)] if distance is not None else 0.0)
            if seg.length_px < limit:
                body = seg.pixels[:-1] if seg.start_is_end else seg.pixels[1:]
                skel[body[:, 0], body[:, 1]] = False
                removed = True
        if not removed:
            break
        skel = thin(skel)  # a removed spur can leave a kink of two pixels at its junction
    return skel


def trim_border(skel: np.ndarray, border_px: int) -> np.ndarray:
    """Clear skeleton pixels within ``border_px`` of the image border (seed 000: 20 px)."""
    out = skel.copy()
    if border_px > 0:
        out[:border_px], out[-border_px:], out[:, :border_px], out[:, -border_px:] = False, False, False, False
    return out


def skeleton_segments(mask: np.ndarray, min_spur_px: float = 10.0, border_px: int = 0) -> list[Segment]:
    """Mask → thinned, pruned, trimmed skeleton → segments (single pixels dropped)."""
    distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    skel = trim_border(prune_spurs(thin(mask), min_spur_px, distance), border_px)
    return [s for s in trace(skel) if len(s.pixels) > 1]
