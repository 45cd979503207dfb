"""Crack pieces on the mesh: the skeleton and width points of one image's segments, ray cast.

Seed 002 projects "crack width feature pairs": each skeleton point with the two edge
points across the local tangent. Cast onto the mesh, the skeleton point places the crack
and the 3D distance between the two edge hits is its width, free of the perspective and
curvature that distort a width measured in the image. Incremental projection (seed
002, "Crack deduplication") keeps, image after image in flight order, only the points
that no earlier image has already placed: a crack seen by four images is counted once.
Given a partial area (:class:`ProjectionResume`), each image's projection is saved there as it
is made, a batch at a time, and a rerun after a kill replays the saved ones instead of casting them again.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from core.partial import ItemFiles, PartialStore, digest
from projection.linking import Linker, Links, PlacedCrack2D
from projection.raycast import MeshCaster, PosedCamera

PARTIAL_BATCH = 16
"""Images whose projections are saved to the partial area at a time (a kill loses at most this many)."""


@dataclass
class Piece:
    """The surface points of one segment of one image that survived de-duplication."""

    image: str
    segment: int
    points: np.ndarray
    """(n, 3) skeleton points on the mesh, ENU metres, in skeleton order."""
    widths_mm: np.ndarray
    """(n,) width at each point (from the nearest width pair of the segment), mm."""
    measured: np.ndarray
    """(n,) True where the width comes from a pair cast at this very point."""
    joint: bool = False
    """The ``reject`` test took it for a joint: kept to absorb the joint's repeats, never reported."""


COUNT_KEYS = ("rays", "rays_full", "hits", "duplicates", "rejected", "linked_points", "matched_segments",
              "linked_segments", "overlap_pairs", "homography_pairs", "mesh_pairs")
"""What one image's projection counts (``ImageProjection.counts``), summed over the images in ``stats.json``."""


@dataclass
class ImageProjection:
    """What projecting one image's features gave."""

    pieces: list[Piece]
    counts: dict[str, int]
    """:data:`COUNT_KEYS`: ``rays`` cast (visibility rays of the exact overlap included) and ``rays_full``, what
    casting every skeleton and edge pixel would cost; ``hits``; ``duplicates``, points dropped because an earlier
    image had already placed them (linked ones included); ``rejected``, segments the ``reject`` test marked as
    joints or formwork lines; ``linked_points``, crack pixels linked to earlier images' points and not cast;
    ``matched_segments``, segments an earlier image's crack was carried onto, ``linked_segments``, those of them
    with linked pixels; ``overlap_pairs``, the earlier images matched, ``homography_pairs`` of them by a
    homography that held, ``mesh_pairs`` by the exact overlap through the mesh."""
    sighted: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(n, 3) every crack point the image placed or saw again (its duplicates included, its joints not):
    which cracks an image found, though the incremental projection keeps only what is new."""
    placed: PlacedCrack2D = field(default_factory=lambda: PlacedCrack2D(np.zeros((0, 2), np.float32),
                                                                       np.zeros((0, 3))))
    """The image's crack pixels with their surface points (cast or linked, joints included): what later
    images link to."""

    def to_files(self) -> dict[str, bytes]:
        """The projection as the files of a partial-area item: counts and pieces as JSON, arrays exactly (npz)."""
        arrays = {"sighted": self.sighted, "placed.pixels": self.placed.pixels, "placed.points": self.placed.points}
        for k, piece in enumerate(self.pieces):
            arrays.update({f"{k}.points": piece.points, f"{k}.widths_mm": piece.widths_mm,
                           f"{k}.measured": piece.measured})
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        document = {"counts": self.counts,
                    "pieces": [{"image": p.image, "segment": p.segment, "joint": p.joint} for p in self.pieces]}
        return {"projection.json": json.dumps(document).encode(), "arrays.npz": buffer.getvalue()}

    @staticmethod
    def from_folder(folder: Path) -> ImageProjection:
        """The projection :meth:`to_files` saved in ``folder``, the same to the bit."""
        document = json.loads((folder / "projection.json").read_text(encoding="utf-8"))
        with np.load(folder / "arrays.npz", allow_pickle=False) as arrays:
            pieces = [Piece(p["image"], p["segment"], arrays[f"{k}.points"], arrays[f"{k}.widths_mm"],
                            arrays[f"{k}.measured"], p["joint"]) for k, p in enumerate(document["pieces"])]
            return ImageProjection(pieces, document["counts"], arrays["sighted"],
                                   PlacedCrack2D(arrays["placed.pixels"], arrays["placed.points"]))


class ProjectionResume:
    """The images an interrupted run projected, kept in ``store``, and this run's, saved there ``batch`` at a time.

    ``store`` must be opened with everything an image's projection depends on: the incremental projection
    of an image depends on every earlier image's, and the joint test on every view and every image's
    lines, so an image's key is only its name within a store of those inputs.
    """

    def __init__(self, store: PartialStore, batch: int = PARTIAL_BATCH) -> None:
        self._store = store
        self._batch = batch
        self._saved = store.index()
        self._pending: dict[str, ItemFiles] = {}
        self.reused = 0
        """Images taken from the interrupted run."""

    def load(self, name: str) -> ImageProjection | None:
        """The saved projection of image ``name``, or None when it must be cast."""
        folder = self._saved.get(digest(name))
        if folder is None:
            return None
        self.reused += 1
        return ImageProjection.from_folder(folder)

    def add(self, name: str, result: ImageProjection) -> None:
        """Keep image ``name``'s projection; save the batch when it is full."""
        self._pending[digest(name)] = result.to_files()
        if len(self._pending) == self._batch:
            self.flush()

    def flush(self) -> None:
        """Save what is kept and not saved yet."""
        self._store.save(self._pending)
        self._pending = {}


TANGENT_PROBE_PX = 2.0
"""How far along the crack's image tangent, each side of a pair's skeleton point, the two probes are cast that
give the crack's 3-D tangent there."""
RAYS_PER_PAIR = 4
"""A width pair casts its two edge points and its two tangent probes."""


def _pair_widths_mm(view: PosedCamera, caster: MeshCaster, pairs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(skeleton px (k, 2), 3D width mm (k,)) of the pairs whose two edge points both hit the mesh.

    The width is the part of the 3-D step between the edge hits that lies across the crack on the surface
    (along the surface normal × the crack's 3-D tangent), as the pair route measures it (``stereo.pair``): a
    profile normal to the crack in an oblique image is oblique to the crack on the surface, and the whole
    step is 1/cos of that angle too long (2.31 mm for 2 mm at 30 degrees). The tangent comes from two probes
    cast ``TANGENT_PROBE_PX`` along the image tangent; where one misses, the whole step."""
    if not pairs:
        return np.zeros((0, 2)), np.zeros(0)
    edges = np.array([pair["edge_px"] for pair in pairs], dtype=float).reshape(-1, 2, 2)
    skeleton = np.array([pair["skeleton_px"] for pair in pairs], dtype=float)
    across = edges[:, 1] - edges[:, 0]
    length = np.linalg.norm(across, axis=1, keepdims=True)
    normal_px = np.where(length > 0, across / np.maximum(length, 1e-12), [[1.0, 0.0]])
    tangent_px = np.stack([-normal_px[:, 1], normal_px[:, 0]], axis=1)
    probes = np.stack([skeleton - TANGENT_PROBE_PX * tangent_px, skeleton + TANGENT_PROBE_PX * tangent_px], axis=1)
    hits = caster.cast_pixels(view, np.concatenate([edges, probes], axis=1).reshape(-1, 2))
    points, ok = hits.points.reshape(-1, 4, 3), hits.ok.reshape(-1, 4)
    good = ok[:, 0] & ok[:, 1]
    step = points[:, 1] - points[:, 0]
    # NaN where the first edge or a probe missed; those, and grazing hits, are not ``probed``.
    across_surface = np.cross(hits.normals.reshape(-1, 4, 3)[:, 0], points[:, 3] - points[:, 2])
    norm = np.linalg.norm(across_surface, axis=1, keepdims=True)
    probed = ok.all(axis=1) & (norm[:, 0] > 0)
    across_unit = across_surface / np.maximum(norm, 1e-12)
    widths = np.where(probed, np.abs(np.einsum("ij,ij->i", step, across_unit)), np.linalg.norm(step, axis=1)) * 1000.0
    return skeleton[good], widths[good]


class PlacedPoints:
    """The points placed so far, asked "is one within the tolerance" while images keep adding more.

    One k-d tree over every placed point, rebuilt for each image, costs the whole mission's
    points per image: quadratic in a flight, hours at tens of thousands of images. Here the
    logarithmic method (Bentley & Saxe, 1980): each tree holds more than twice the points of
    the next, a new image's points merging with the small trees until that holds again; a
    merged tree is at least 1.5 times the largest it absorbed, so each point is rebuilt
    into a tree O(log n) times, and a query asks at most log2(n) + 1 trees. A point has a neighbour
    within the tolerance in the union exactly when it has one in some tree, so the answers
    are those of the single tree.
    """

    def __init__(self) -> None:
        self._trees: list[tuple[np.ndarray, cKDTree]] = []

    def __len__(self) -> int:
        return sum(len(points) for points, _ in self._trees)

    @property
    def tree_count(self) -> int:
        """How many trees hold the points (at most about log2 of the number of additions)."""
        return len(self._trees)

    def add(self, points: np.ndarray) -> None:
        """Place ``points`` (n, 3)."""
        batch = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(batch) == 0:
            return
        while self._trees and len(self._trees[-1][0]) <= 2 * len(batch):
            batch = np.concatenate([self._trees.pop()[0], batch])
        self._trees.append((batch, cKDTree(batch)))

    def near(self, points: np.ndarray, tolerance_m: float) -> np.ndarray:
        """(n,) True where a placed point lies within ``tolerance_m`` of ``points[i]``."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        found = np.zeros(len(points), bool)
        for _, tree in self._trees:
            found |= np.isfinite(tree.query(points, distance_upper_bound=tolerance_m)[0])
        return found


Oblique = Callable[[np.ndarray, PosedCamera], np.ndarray]
"""(points (n, 3), view) -> (n,) True where the view sees the points too obliquely to place a crack."""


def _cast_pairs(pairs: list[dict], skeleton: np.ndarray, linked: np.ndarray) -> list[dict]:
    """The width pairs to cast: those whose skeleton point is not linked (all of them if that leaves none for a
    segment with pixels not linked, whose widths would otherwise be lost)."""
    if not pairs or not linked.any():
        return pairs
    nearest = cKDTree(skeleton).query(np.array([pair["skeleton_px"] for pair in pairs], dtype=float))[1]
    kept = [pair for pair, index in zip(pairs, nearest, strict=True) if not linked[index]]
    return kept if kept or linked.all() else pairs


def project_features(view: PosedCamera, features: dict, caster: MeshCaster,
                     placed: PlacedPoints | None, duplicate_tolerance_m: float,
                     reject: Callable[[np.ndarray, PosedCamera], bool] | None = None,
                     oblique: Oblique | None = None, links: Links | None = None) -> ImageProjection:
    """Cast one image's segments; drop points within ``duplicate_tolerance_m`` of points already ``placed``.

    ``links`` (over the image's segments' skeleton pixels, in order): pixels linked to an earlier image's points
    take those points and are not cast, nor are their width pairs.
    ``reject`` (a joint test) marks a whole segment as a joint from its hits and the view; it is still
    placed, so the next image's pieces of the same joint are recognised as repeats.
    ``oblique`` drops hits the view sees too obliquely (beyond the mesh's own grazing flag).
    """
    pieces: list[Piece] = []
    sighted: list[np.ndarray] = []
    placed_pixels: list[np.ndarray] = []
    placed_points: list[np.ndarray] = []
    counts = dict.fromkeys(COUNT_KEYS, 0)
    start = 0
    for segment in features.get("segments", []):
        skeleton = np.asarray(segment["skeleton_px"], dtype=float).reshape(-1, 2)
        if len(skeleton) == 0:
            continue
        span = slice(start, start + len(skeleton))
        start += len(skeleton)
        linked = links.linked[span] if links is not None else np.zeros(len(skeleton), bool)
        skipped = links.skipped[span] if links is not None else np.zeros(len(skeleton), bool)
        pairs = segment.get("pairs", [])
        counts["rays_full"] += len(skeleton) + RAYS_PER_PAIR * len(pairs)
        if links is not None and links.matched[span].any():
            counts["matched_segments"] += 1
            counts["linked_segments"] += int(linked.any())
        counts["linked_points"] += int(linked.sum())
        points = np.full((len(skeleton), 3), np.nan)
        keep = linked.copy()
        if links is not None:
            points[linked] = links.points[span][linked]
            if oblique is not None and linked.any():
                keep[linked] = ~oblique(points[linked], view)
        cast = ~linked & ~skipped
        if cast.any():
            hits = caster.cast_pixels(view, skeleton[cast])
            counts["rays"] += int(cast.sum())
            good = hits.ok
            if oblique is not None and good.any():
                good = good & ~oblique(np.where(good[:, None], hits.points, 0.0), view)
            points[cast] = hits.points
            keep[cast] = good
        cast_pairs = _cast_pairs(pairs, skeleton, linked | skipped)
        pair_px, pair_mm = _pair_widths_mm(view, caster, cast_pairs)
        counts["rays"] += RAYS_PER_PAIR * len(cast_pairs)
        counts["hits"] += int(keep.sum())
        if not keep.any():
            continue
        placed_pixels.append(skeleton[keep].astype(np.float32))
        placed_points.append(points[keep])
        if len(pair_mm) == 0 and not linked.any():
            continue
        points = points[keep]
        joint = reject is not None and reject(points, view)
        counts["rejected"] += int(joint)
        if not joint:
            sighted.append(points)
        if len(pair_mm) == 0:  # every pixel linked: seen again, nothing new to place
            continue
        # Each skeleton point takes the width of the nearest pair along the image (pairs are dense on a skeleton).
        nearest = cKDTree(pair_px).query(skeleton[keep])[1]
        widths = pair_mm[nearest]
        measured = np.linalg.norm(pair_px[nearest] - skeleton[keep], axis=1) < 0.5
        if placed is not None:
            fresh = ~placed.near(points, duplicate_tolerance_m)
            counts["duplicates"] += int((~fresh).sum())
            points, widths, measured = points[fresh], widths[fresh], measured[fresh]
        if len(points):
            pieces.append(Piece(features["image"], int(segment["id"]), points, widths, measured, joint))
    if links is not None:
        for key in ("overlap_pairs", "homography_pairs", "mesh_pairs"):
            counts[key] = int(links.counts[key])
        counts["rays"] += int(links.counts["visibility_rays"])
    placed_2d = PlacedCrack2D(np.concatenate(placed_pixels) if placed_pixels else np.zeros((0, 2), np.float32),
                              np.concatenate(placed_points) if placed_points else np.zeros((0, 3)))
    return ImageProjection(pieces, counts, np.concatenate(sighted) if sighted else np.zeros((0, 3)), placed_2d)


def skeleton_pixels(features: dict) -> np.ndarray:
    """(n, 2) the skeleton pixels of an image's segments, in segment order (what :class:`Links` are over)."""
    parts = [np.asarray(segment["skeleton_px"], dtype=float).reshape(-1, 2) for segment in features.get("segments", [])]
    return np.concatenate(parts) if parts else np.zeros((0, 2))


def project_incrementally(views: dict[str, PosedCamera], features: dict[str, dict], caster: MeshCaster,
                          duplicate_tolerance_m: float, linker: Linker, progress=None,
                          reject: Callable[[np.ndarray, PosedCamera], bool] | None = None,
                          oblique: Oblique | None = None, resume: ProjectionResume | None = None
                          ) -> tuple[list[Piece], dict[str, int], dict[str, np.ndarray]]:
    """Project every image's features in the ``linker``'s flight order; return the pieces, counts and sightings.

    Each image's crack pixels are first linked to what its covisible earlier images placed (``linker``; its
    mode ``off`` links nothing and casts everything); what is cast is de-duplicated against every point placed
    so far (3 D), and the 3-D merge consolidates the rest. The sightings are each image's
    :attr:`ImageProjection.sighted` points. ``resume``: replay the images an interrupted run projected, and save
    this run's.
    """
    pieces: list[Piece] = []
    sightings: dict[str, np.ndarray] = {}
    counts = dict.fromkeys(COUNT_KEYS, 0) | {"images": 0}
    placed = PlacedPoints()
    for position, name in enumerate(linker.order):
        if name not in views or name not in features:
            continue
        result = resume.load(name) if resume is not None else None
        if result is None:
            links = linker.links(name, views[name], skeleton_pixels(features[name]))
            result = project_features(views[name], features[name], caster, placed, duplicate_tolerance_m, reject,
                                      oblique, links)
            if resume is not None:
                resume.add(name, result)
        linker.placed(name, position, result.placed)
        pieces += result.pieces
        sightings[name] = result.sighted
        for piece in result.pieces:
            placed.add(piece.points)
        for key in COUNT_KEYS:
            counts[key] += result.counts[key]
        counts["images"] += 1
        if progress is not None:
            progress(name)
    if resume is not None:
        resume.flush()
    return pieces, counts, sightings


#: An image found a crack when at least this many of its sighted points (one per skeleton pixel, about one
#: GSD apart) lie within the duplicate tolerance of the crack: some 10 GSD of it. A crack crossing
#: another at a right angle passes about 2 × 3 of its points that near the other.
FOUND_MIN_POINTS = 10


def finders(cracks_points: list[np.ndarray], sightings: dict[str, np.ndarray], radius_m: float,
            min_points: int = FOUND_MIN_POINTS) -> list[list[str]]:
    """For each crack (its points, (n, 3)), the images with ``min_points`` sighted points within ``radius_m``.

    The incremental projection keeps only the points no earlier image placed, so the images whose
    pieces make up a crack are a few of those that found it; confidence counts all of them.
    """
    names = [name for name, points in sightings.items() if len(points)]
    if not names:
        return [[] for _ in cracks_points]
    owner = np.repeat(np.arange(len(names)), [len(sightings[name]) for name in names])
    tree = cKDTree(np.concatenate([sightings[name] for name in names]))
    found = []
    for points in cracks_points:
        near = tree.query_ball_point(np.asarray(points).reshape(-1, 3), r=radius_m)
        hits = np.unique(np.concatenate([np.asarray(ix, np.int64) for ix in near])) if len(near) else []
        counts = np.bincount(owner[hits], minlength=len(names))
        found.append([names[k] for k in np.flatnonzero(counts >= min_points)])
    return found
