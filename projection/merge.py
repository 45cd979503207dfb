"""3D merge: crack pieces on the surface into cracks, each a skeleton graph ordered into polylines.

Pieces whose points come within ``link_m`` of each other are one crack (union-find over a
k-d tree, so a crack continued from image to image joins up whatever the flight order).
So are pieces whose ends face each other across a gap shorter than ``gap_m``: the
segmentation broke a crack where it thinned below resolution, and the crack goes on along
its own direction (each end within ``link_m`` of the other's forward cone, ``_gap_links``).
A crack's points are thinned on a grid of ``spacing_m``, linked to their neighbours
within ``link_m`` and reduced to a minimum spanning tree: the tree's longest path is the
crack's main polyline and the longest paths hanging off it are its branches (spurs
shorter than ``min_branch_m`` are dropped, as seed 000 prunes skeleton spurs). The
polylines are smoothed with a short moving average, since the tree zig-zags between
points placed by different images a fraction of a millimetre apart.

Last, cracks whose polylines run on into each other across a longer gap are one crack
(``join_collinear``): a crack that thins below resolution over a stretch, or that the
segmentation lost there, leaves two long pieces in line. The gap may be as long as a
fraction of the shorter piece, because a long piece's direction is known well; the bridge
is part of the crack's polyline (``MergedCrack.bridges``) and counts in its length, not in
its widths or area.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree

from core.stats import mad_sigma
from geometry.gaps import end_tangent, facing
from geometry.polylines import arc_length
from projection.pieces import Piece

GAP_CONE_DEG = 30.0
"""Half-angle of the forward cone across a short gap (``cluster_pieces``, ``CollinearRule.short_gap_m``)."""


@dataclass
class MergedCrack:
    """A crack after the merge: main polyline, branches, and where its points came from."""

    main: np.ndarray
    main_widths_mm: np.ndarray
    branches: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    images: list[str] = field(default_factory=list)
    pieces: list[tuple[str, int]] = field(default_factory=list)
    width_spread_mm: float = 0.0
    """Robust spread (``mad_sigma``) of the point widths about the polyline's widths."""
    bridges: list[int] = field(default_factory=list)
    """Segments ``(k, k + 1)`` of ``main`` that bridge a gap no image saw a crack in."""

    @property
    def length_m(self) -> float:
        """Length along the main polyline and the branches (bridges included)."""
        return float(sum(arc_length(points)[-1] for points in (self.main, *(b for b, _ in self.branches))))


def _groups(links: np.ndarray, count: int) -> list[list[int]]:
    graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(count, count))
    _, labels = connected_components(graph, directed=False)
    return [list(np.flatnonzero(labels == label)) for label in np.unique(labels)]


def _piece_ends(piece: Piece, reach_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The two ends of a piece's skeleton path, each with its outward unit tangent.

    A piece's points are one skeleton path in order (pieces.py), so its ends are its first
    and last points: a piece's ends, not the extremes of a whole group along its axis, since
    a group holds the crumbs other images added beside it (4 points that image 0012_3 of
    the demo added off the side of crack A's top were the extreme of A's lower group). The
    tangent is fitted to this piece's own points within ``reach_m`` of the end and points
    away from them.
    """
    points = piece.points
    ends = []
    for at_start in (True, False):
        tangent = end_tangent(points, at_start, reach_m)
        if tangent is not None:
            ends.append((points[0] if at_start else points[-1], tangent))
    return ends


def _gap_links(groups: list[list[int]], pieces: list[Piece], gap_m: float, link_m: float,
               max_angle_deg: float) -> np.ndarray:
    """Pairs of groups with piece ends that face each other across a gap shorter than ``gap_m``.

    A crack the segmentation broke (a stretch below resolution, a shadow) goes on along its
    own direction: each end must lie within ``link_m`` of the other end's forward cone of
    half-angle ``max_angle_deg`` about its tangent. The cone alone is what an angle test
    between the gap and the tangents checks; it is blunted by ``link_m`` because that is the
    distance within which points are one crack anyway (the link rule), and because ends are
    placed no better than that: across a gap of a few GSD, a sideways offset of a few GSD
    (a meander, a point that another image placed, a tangent fitted to a short piece) is tens
    of degrees: the demo's crack A fell apart into two cracks across 15 mm (16 GSD), the gap 35
    and 39 degrees off the two tangents (8.6 and 9.4 mm sideways), yet 1.3 and 2.3 mm from the
    cones. Parallel cracks side by side stay apart: their ends lie off each other's cone by
    about their spacing.
    """
    owner = np.full(len(pieces), -1)
    for g, members in enumerate(groups):
        owner[members] = g
    ends = [(owner[i], end, tangent) for i, piece in enumerate(pieces) for end, tangent in _piece_ends(piece, gap_m)]
    if len(ends) < 2:
        return np.zeros((0, 2), dtype=int)
    pairs = cKDTree(np.array([end for _, end, _ in ends])).query_pairs(gap_m, output_type="ndarray")
    links = set()
    for a, b in pairs:
        (group_a, end_a, out_a), (group_b, end_b, out_b) = ends[a], ends[b]
        if group_a == group_b or (min(group_a, group_b), max(group_a, group_b)) in links:
            continue
        if facing(end_a, out_a, end_b, out_b, max_angle_deg, link_m):
            links.add((min(group_a, group_b), max(group_a, group_b)))
    return np.array(sorted(links), dtype=int).reshape(-1, 2)


def cluster_pieces(pieces: list[Piece], link_m: float, gap_m: float = 0.0,
                   max_angle_deg: float = GAP_CONE_DEG) -> list[list[int]]:
    """Groups of piece indices: points within ``link_m`` of each other, or ends facing across a gap < ``gap_m``."""
    if not pieces:
        return []
    owner = np.concatenate([np.full(len(p.points), i) for i, p in enumerate(pieces)])
    pairs = cKDTree(np.concatenate([p.points for p in pieces])).query_pairs(link_m, output_type="ndarray")
    groups = _groups(owner[pairs] if len(pairs) else np.zeros((0, 2), dtype=int), len(pieces))
    if gap_m <= link_m or len(groups) < 2:
        return groups
    joined = _groups(_gap_links(groups, pieces, gap_m, link_m, max_angle_deg), len(groups))
    return [[piece for g in group for piece in groups[g]] for group in joined]


def _thin(points: np.ndarray, widths: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One node per occupied grid cell: the mean point and the median width of the cell."""
    cells = np.floor(points / spacing_m).astype(np.int64)
    _, inverse = np.unique(cells, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    count = np.bincount(inverse)
    nodes = np.stack([np.bincount(inverse, weights=points[:, k]) / count for k in range(3)], axis=1)
    order = np.argsort(inverse, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(count)])
    node_widths = np.array([np.median(widths[order[bounds[i]:bounds[i + 1]]]) for i in range(len(count))])
    return nodes, node_widths


def _tree(nodes: np.ndarray, link_m: float):
    pairs = cKDTree(nodes).query_pairs(link_m, output_type="ndarray")
    if len(pairs) == 0:
        return None
    weights = np.linalg.norm(nodes[pairs[:, 0]] - nodes[pairs[:, 1]], axis=1)
    graph = coo_matrix((weights, (pairs[:, 0], pairs[:, 1])), shape=(len(nodes), len(nodes)))
    tree = minimum_spanning_tree(graph)
    return tree + tree.T


def _path(predecessors: np.ndarray, end: int) -> list[int]:
    path = [end]
    while predecessors[path[-1]] >= 0:
        path.append(int(predecessors[path[-1]]))
    return path[::-1]


def _longest_path(tree, start: int, allowed: np.ndarray) -> list[int]:
    """The longest path from ``start`` through ``allowed`` nodes of the tree."""
    distances, predecessors = dijkstra(tree, indices=start, return_predecessors=True)
    distances = np.where(allowed & np.isfinite(distances), distances, -1.0)
    return _path(predecessors, int(np.argmax(distances)))


def smooth(polyline: np.ndarray, window: int = 5) -> np.ndarray:
    """Moving average along a polyline (the ends kept in place, the window shrunk near them)."""
    if len(polyline) <= 2 or window <= 1:
        return polyline
    half = window // 2
    out = polyline.copy()
    for i in range(1, len(polyline) - 1):
        reach = min(half, i, len(polyline) - 1 - i)
        out[i] = polyline[i - reach:i + reach + 1].mean(axis=0)
    return out


def skeleton_polylines(nodes: np.ndarray, link_m: float, min_branch_m: float) -> tuple[list[int], list[list[int]]]:
    """(main path, branches) as node indices of the minimum spanning tree of ``nodes``."""
    tree = _tree(nodes, link_m)
    if tree is None:
        return [0], []
    component = connected_components(tree, directed=False)[1]
    largest = component == np.bincount(component).argmax()
    start = int(np.flatnonzero(largest)[0])
    end = _longest_path(tree, start, largest)[-1]
    main = _longest_path(tree, end, largest)
    on_path = np.zeros(len(nodes), dtype=bool)
    on_path[main] = True
    branches: list[list[int]] = []
    # Each branch: from its attachment node on the path, the longest walk through nodes not yet used.
    for _ in range(len(nodes)):
        free = largest & ~on_path
        if not free.any():
            break
        distances, predecessors, _ = dijkstra(tree, indices=np.flatnonzero(on_path), min_only=True,
                                              return_predecessors=True)
        reach = np.where(free & np.isfinite(distances), distances, -1.0)
        tip = int(np.argmax(reach))
        branch = _path(predecessors, tip)
        on_path[branch] = True
        if reach[tip] < min_branch_m:
            break
        branches.append(branch)
    return main, branches


def _polyline(path: list[int], nodes: np.ndarray, node_widths: np.ndarray, near: cKDTree, widths: np.ndarray,
              spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A smoothed path and, at each of its points, the median width of the crack points around it."""
    line = smooth(nodes[path])
    around = near.query_ball_point(line, r=spacing_m)
    return line, np.array([np.median(widths[ix]) if ix else node_widths[path[k]] for k, ix in enumerate(around)])


@dataclass(frozen=True)
class CollinearRule:
    """When two merged cracks in line are one crack across a gap (``join_collinear``)."""

    gap_ratio: float
    """The gap is at most this fraction of the shorter crack's length ..."""
    max_gap_m: float
    """... and at most this long."""
    max_angle_deg: float
    """Each end lies in the other's forward cone of this half-angle (blunted by ``link_m``)."""
    link_m: float
    short_gap_m: float = 0.0
    """A gap up to this long is the pieces' gap rule again (``cluster_pieces``), on the cracks' own
    polylines: no length ratio, the cone of ``short_angle_deg``. The pieces' ends are not the
    crack's: the half-size pier's P1 stayed two cracks across 29 mm (26 GSD), 37 and 23 degrees
    off the two polylines' directions, 3.5 and 0 mm outside their 30-degree cones."""
    short_angle_deg: float = GAP_CONE_DEG


def _line_ends(main: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(end point, outward unit direction) at the start and the end of a polyline.

    The direction is the chord to the end from a third of the way along, so that a meander
    near the end does not turn it: only a long crack's ends take part in a long bridge.
    """
    arc = arc_length(main)
    if len(main) < 2 or arc[-1] <= 0:
        return []
    third = arc[-1] / 3.0
    start_back = main[int(np.searchsorted(arc, third))]
    end_back = main[int(np.searchsorted(arc, arc[-1] - third))]
    return [(main[0], (main[0] - start_back) / max(np.linalg.norm(main[0] - start_back), 1e-12)),
            (main[-1], (main[-1] - end_back) / max(np.linalg.norm(main[-1] - end_back), 1e-12))]


def _best_bridge(cracks: list[MergedCrack], rule: CollinearRule) -> tuple[int, int, int, int] | None:
    """(crack a, its end 0/1, crack b, its end 0/1) of the shortest admissible bridge, or None."""
    lengths = [arc_length(c.main)[-1] for c in cracks]
    ends = [(i, e, point, out) for i, c in enumerate(cracks) for e, (point, out) in enumerate(_line_ends(c.main))]
    best, best_gap = None, np.inf
    for k, (a, end_a, point_a, out_a) in enumerate(ends):
        for b, end_b, point_b, out_b in ends[k + 1:]:
            gap = point_b - point_a
            length = float(np.linalg.norm(gap))
            short = length <= rule.short_gap_m
            if (a == b or length >= best_gap or length > rule.max_gap_m
                    or (not short and length > rule.gap_ratio * min(lengths[a], lengths[b]))):
                continue
            angle = rule.short_angle_deg if short else rule.max_angle_deg
            if facing(point_a, out_a, point_b, out_b, angle, rule.link_m):
                best, best_gap = (a, end_a, b, end_b), length
    return best


def _bridged(first: MergedCrack, first_end: int, second: MergedCrack, second_end: int) -> MergedCrack:
    """One crack: ``first`` running into ``second`` across the bridge between the named ends."""
    def oriented(crack: MergedCrack, reverse: bool) -> tuple[np.ndarray, np.ndarray, list[int]]:
        if not reverse:
            return crack.main, crack.main_widths_mm, crack.bridges
        return crack.main[::-1], crack.main_widths_mm[::-1], [len(crack.main) - 2 - k for k in crack.bridges]
    main_a, widths_a, bridges_a = oriented(first, first_end == 0)      # ends at the bridge
    main_b, widths_b, bridges_b = oriented(second, second_end == 1)    # starts at it
    count_a, count_b = len(first.pieces), len(second.pieces)
    return MergedCrack(main=np.concatenate([main_a, main_b]),
                       main_widths_mm=np.concatenate([widths_a, widths_b]),
                       branches=first.branches + second.branches,
                       images=sorted({*first.images, *second.images}),
                       pieces=first.pieces + second.pieces,
                       width_spread_mm=(first.width_spread_mm * count_a + second.width_spread_mm * count_b)
                       / max(count_a + count_b, 1),
                       bridges=[*bridges_a, len(main_a) - 1, *(len(main_a) + k for k in bridges_b)])


def join_collinear(cracks: list[MergedCrack], rule: CollinearRule) -> list[MergedCrack]:
    """Join cracks in line across gaps (module docstring), shortest bridge first, until none is left."""
    cracks = list(cracks)
    while (bridge := _best_bridge(cracks, rule)) is not None:
        a, end_a, b, end_b = bridge
        joined = _bridged(cracks[a], end_a, cracks[b], end_b)
        cracks = [c for k, c in enumerate(cracks) if k not in (a, b)] + [joined]
    return cracks


def merge_pieces(pieces: list[Piece], spacing_m: float, link_m: float, min_branch_m: float,
                 gap_m: float = 0.0, collinear: CollinearRule | None = None) -> list[MergedCrack]:
    """Merge pieces into cracks (see the module docstring); widths are medians near each polyline node."""
    cracks = []
    for group in cluster_pieces(pieces, link_m, gap_m):
        members = [pieces[i] for i in group]
        points = np.concatenate([p.points for p in members])
        widths = np.concatenate([p.widths_mm for p in members])
        nodes, node_widths = _thin(points, widths, spacing_m)
        main, branches = skeleton_polylines(nodes, max(link_m, gap_m), min_branch_m)
        near = cKDTree(points)
        main_line, main_widths = _polyline(main, nodes, node_widths, near, widths, spacing_m)
        node_of_point = cKDTree(nodes).query(points)[1]
        spread = mad_sigma(widths - node_widths[node_of_point])
        cracks.append(MergedCrack(main=main_line, main_widths_mm=main_widths,
                                  branches=[_polyline(b, nodes, node_widths, near, widths, spacing_m)
                                            for b in branches],
                                  images=sorted({p.image for p in members}),
                                  pieces=[(p.image, p.segment) for p in members], width_spread_mm=spread))
    return join_collinear(cracks, collinear) if collinear is not None else cracks
