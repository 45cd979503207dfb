"""Incremental projection's links: which of a new image's crack pixels earlier images already placed (seed 002).

Seed 002 ("crack projection") projects each new image only where no earlier image already covered it: the
images are matched with SURF, a RANSAC homography maps the earlier image into the new one, and the crack
pixels inside the overlap that fall on the earlier image's projected crack are not projected again. Here, in
flight order (capture time, then name), each image is matched with the earlier images it shares the most
SfM points with (its covisible images, not only the one before it), and with each of them:

* ``surf``: SURF keypoints of both images (:mod:`projection.surf`, at a working resolution), ratio matches
  and a USAC homography (:mod:`projection.matching`) carry the earlier image's crack pixels into this one;
* ``mesh``: the exact overlap through the mesh: the earlier image's placed 3-D crack points projected into
  this camera, kept where this camera sees them (sight lines cast to them, counted as cast rays; where the
  line is clear but the surface too oblique, the pixel is neither linked nor cast: its hit would be grazing,
  and dropped).

A crack pixel of the new image within the duplicate tolerance of a carried earlier crack pixel is *linked*
to that earlier 3-D point: it takes that point's position and is not cast. A homography is a plane's map and
a tower is not a plane, so a surf link is kept only where the camera model agrees (the earlier 3-D point
projects within the tolerance of the pixel too); where fewer than half of a pair's surf candidates agree,
or no homography is found, that pair uses the mesh's exact overlap instead: "the homography does not hold".
Crack pixels the view cannot place at all (in frame cells whose four corners miss the mesh or see it too
obliquely: :func:`unplaceable`) are not cast either. Everything else is cast as before, and the 3-D
de-duplication and merge stay the final consolidation.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from projection.matching import SurfMatcher, last_uses, warp_points
from projection.raycast import MeshCaster, PosedCamera
from projection.surf import SurfParams

log = logging.getLogger(__name__)

LinkMode = Literal["surf", "mesh", "off"]

HOLDS_SHARE = 0.5
"""A pair's homography holds when at least this share of the crack pixels it carries onto this image's crack
are confirmed by the camera model; below it the pair takes the exact overlap through the mesh."""
HOLDS_MIN_CANDIDATES = 5
"""... judged only over this many candidates or more (fewer say nothing either way, and are confirmed one by one)."""


@dataclass(frozen=True)
class LinkSettings:
    """How the new image's crack pixels are linked to earlier images' placed points."""

    mode: LinkMode
    tolerance_px: float
    """A crack pixel within this of a carried earlier crack pixel is the same point (the duplicate tolerance)."""
    neighbours: int = 6
    """Earlier covisible images each new image is matched with (the most shared SfM points first)."""
    min_shared_points: int = 15
    """Fewer shared SfM points than this and two images are not covisible."""
    surf_max_side_px: int = 256
    """SURF runs on the image reduced (JPEG's own reduced decoding) until its long side is at most this."""
    surf: SurfParams = SurfParams(threshold=1e-6, max_keypoints=150, upright=True)
    """The strongest 150 keypoints whatever the contrast (concrete's blob responses are an order of magnitude
    below the 4e-4 of Bay's textured scenes: no keypoint at all at 500 px on a simulated tower's views);
    upright (U-SURF, Bay et al. 2008, section 4.1) since an inspection camera's gimbal keeps the horizon level."""


def flight_order(names: Iterable[str], capture_times: dict[str, str] | None = None) -> list[str]:
    """Image names in flight order: capture time (ISO 8601), then name; images without a time first, by name."""
    times = capture_times or {}
    return sorted(names, key=lambda name: (bool(times.get(name)), times.get(name) or "", name))


def shared_point_counts(point_ids: np.ndarray, image_index: np.ndarray) -> Counter:
    """How many 3-D points each pair of images shares, from the model's observations (point id, image index).

    The observations are sorted by point and every pair within a track counted at once per offset, so the cost
    is the observations times the longest track, never the number of image pairs."""
    order = np.lexsort((image_index, point_ids))
    points, images = np.asarray(point_ids)[order], np.asarray(image_index)[order]
    counts: Counter = Counter()
    for offset in range(1, len(points)):
        same = points[offset:] == points[:-offset]
        if not same.any():
            break
        a, b = images[:-offset][same], images[offset:][same]
        distinct = a != b
        keys, tally = np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)])[:, distinct], axis=1,
                                return_counts=True)
        counts.update({(int(i), int(j)): int(n) for (i, j), n in zip(keys.T, tally, strict=True)})
    return counts


def covisible_earlier(order: list[str], pair_counts: dict[tuple[str, str], int], settings: LinkSettings
                      ) -> dict[str, list[str]]:
    """For each image, the earlier images in ``order`` it is matched with: up to ``settings.neighbours`` of those
    sharing at least ``min_shared_points`` points with it, the most shared first (ties: the latest)."""
    rank = {name: k for k, name in enumerate(order)}
    candidates: dict[str, list[tuple[int, int, str]]] = {name: [] for name in order}
    for (a, b), shared in pair_counts.items():
        if shared < settings.min_shared_points or a not in rank or b not in rank:
            continue
        early, late = (a, b) if rank[a] < rank[b] else (b, a)
        candidates[late].append((-shared, -rank[early], early))
    return {name: [early for _, _, early in sorted(found)[:settings.neighbours]]
            for name, found in candidates.items()}


def footprint_counts(views: dict[str, PosedCamera], caster: MeshCaster, grid: int = 5
                     ) -> tuple[dict[tuple[str, str], int], int]:
    """Covisibility without SfM points (a model of cameras only): each image's ``grid`` x ``grid`` pixels cast
    onto the mesh, and for each pair the number of either's footprint points inside the other's frame, scaled
    to a share of 100 points; also the rays cast."""
    names = sorted(views)
    footprints = {}
    for name in names:
        width, height = views[name].size
        u, v = np.meshgrid((np.arange(grid) + 0.5) * width / grid, (np.arange(grid) + 0.5) * height / grid)
        hits = caster.cast_pixels(views[name], np.column_stack([u.ravel(), v.ravel()]))
        footprints[name] = hits.points[hits.ok]
    counts = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            inside = int(views[a].in_frame(footprints[b])[1].sum()) + int(views[b].in_frame(footprints[a])[1].sum())
            if inside:
                counts[(a, b)] = round(100 * inside / (2 * grid * grid))
    return counts, len(names) * grid * grid


@dataclass
class PlacedCrack2D:
    """An image's crack pixels that have a place on the mesh (cast or linked), joints included."""

    pixels: np.ndarray
    """(m, 2) float32, the image's own pixels."""
    points: np.ndarray
    """(m, 3) their surface points, ENU metres."""


@dataclass
class Links:
    """The links of one new image's crack pixels: where earlier images already placed them."""

    linked: np.ndarray
    """(n,) True where the pixel is linked and not cast."""
    points: np.ndarray
    """(n, 3) the earlier surface point a linked pixel takes (NaN where not linked)."""
    counts: Counter = field(default_factory=Counter)
    """``overlap_pairs``, ``homography_pairs``, ``mesh_pairs``, ``visibility_rays`` (the probes' and sight lines'
    rays)."""
    matched: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """(n,) True where an earlier crack pixel was carried within the tolerance (linked or not)."""
    skipped: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """(n,) True where the view cannot place the pixel, so it is neither cast (its hit would be a miss or
    grazing, and dropped) nor linked: its earlier point is in clear sight but too oblique, or it lies in a
    cell of the frame whose four corners all miss the mesh or see it too obliquely (:func:`unplaceable`)."""


def matched_images(earlier: dict[str, list[str]]) -> set[str]:
    """The images that take part in a pair: those with covisible earlier images, and those images."""
    return {name for name, names in earlier.items() if names} | {early for names in earlier.values() for early in names}


def _nearest_candidates(pixels: np.ndarray, carried: np.ndarray, radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """For each of this image's crack ``pixels`` within ``radius_px`` of a ``carried`` pixel: (its index, the
    nearest carried index)."""
    finite = np.flatnonzero(np.isfinite(carried).all(axis=1))
    if not len(finite) or not len(pixels):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    distance, nearest = cKDTree(carried[finite]).query(pixels, distance_upper_bound=radius_px)
    near = np.flatnonzero(np.isfinite(distance))
    return near, finite[nearest[near]]


VISIBILITY_SAMPLE = 8
"""The exact overlap's sight lines are first cast to every 8th candidate of a pair (along this image's crack
pixels): a crack's stretch is occluded or grazed as a whole, not pixel by pixel, so when all of them are clear
and not grazing the rest are taken as such; otherwise every candidate is asked."""


def _sight(view: PosedCamera, points: np.ndarray, caster: MeshCaster) -> tuple[np.ndarray, np.ndarray, int]:
    """(seen, grazed, rays): whether ``view`` sees the earlier surface ``points`` (n, 3) well enough to place a
    crack, whether it sees them only too obliquely to (casting them would give a grazing hit, dropped), and the
    rays cast to tell."""
    if not len(points):
        return np.zeros(0, bool), np.zeros(0, bool), 0
    sample = np.arange(0, len(points), VISIBILITY_SAMPLE)
    clear, grazing = caster.sight_lines(view, points[sample])
    if (clear & ~grazing).all():
        return np.ones(len(points), bool), np.zeros(len(points), bool), len(sample)
    clear, grazing = caster.sight_lines(view, points)
    return clear & ~grazing, clear & grazing, len(sample) + len(points)


PROBE_CELLS = 16
"""The frame is cut into cells a sixteenth of its width for :func:`unplaceable`: 62 px at 1000 px, 5 % of the
view's footprint. The structure's silhouette is a convex outline at that scale (a tower, a pier's faces), so a
cell whose four corners all miss the mesh lies off it; a box face is a plane, a cylinder's incidence changes
monotonically across a cell, so a cell whose four corners all see the surface too obliquely does too."""


def unplaceable(view: PosedCamera, pixels: np.ndarray, caster: MeshCaster,
                oblique: Callable[[np.ndarray, PosedCamera], np.ndarray] | None = None) -> tuple[np.ndarray, int]:
    """(n,) crack ``pixels`` the view cannot place, and the rays cast to tell: those in frame cells (of
    :data:`PROBE_CELLS` across) whose four corners all miss the mesh or hit it grazing or too ``oblique``. Only
    the cells that hold crack pixels are probed, so the cost follows the cracks, not the frame. On the full-size
    pier scene 77 % of the segmented pixels gave no usable hit (a miss, or too oblique)."""
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    if not len(pixels):
        return np.zeros(0, bool), 0
    width, height = view.size
    step = width / PROBE_CELLS
    cells = np.floor(pixels / step).astype(np.int64)
    occupied, index = np.unique(cells, axis=0, return_inverse=True)
    offsets = np.array([[0, 0], [1, 0], [0, 1], [1, 1]])
    corners, corner_index = np.unique((occupied[:, None, :] + offsets[None]).reshape(-1, 2), axis=0,
                                      return_inverse=True)
    corner_px = np.minimum(corners * step, [width - 0.5, height - 0.5])
    hits = caster.cast_pixels(view, np.maximum(corner_px, 0.5))
    usable = hits.ok
    if oblique is not None and usable.any():
        usable = usable & ~oblique(np.where(usable[:, None], hits.points, 0.0), view)
    cell_usable = usable[corner_index.reshape(-1, 4)].any(axis=1)
    return ~cell_usable[index.ravel()], len(corners)


def link_pixels(view: PosedCamera, pixels: np.ndarray, earlier: list[tuple[str, PlacedCrack2D]],
                caster: MeshCaster, settings: LinkSettings,
                homographies: dict[str, tuple[np.ndarray, float] | None],
                oblique: Callable[[np.ndarray, PosedCamera], np.ndarray] | None = None) -> Links:
    """Link this image's crack ``pixels`` (n, 2) to the points its covisible ``earlier`` images placed, through
    the ``homographies`` from them (``surf``) or the mesh (where there is none, or it does not hold); skip those
    the view cannot place (:func:`unplaceable`, with the ``oblique`` test of the design surface)."""
    pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
    links = Links(np.zeros(len(pixels), bool), np.full((len(pixels), 3), np.nan), Counter(),
                  np.zeros(len(pixels), bool), np.zeros(len(pixels), bool))
    if settings.mode == "off":
        return links
    links.skipped, links.counts["visibility_rays"] = unplaceable(view, pixels, caster, oblique)
    tolerance = settings.tolerance_px
    for earlier_name, placed in earlier:
        if not len(placed.points) or links.linked.all():
            continue
        links.counts["overlap_pairs"] += 1
        open_ = np.flatnonzero(~links.linked & ~links.skipped)
        fit = homographies.get(earlier_name)
        confirmed = None
        if fit is not None:
            matrix, rms_px = fit
            near, source = _nearest_candidates(pixels[open_], warp_points(matrix, placed.pixels),
                                               tolerance + 2.0 * rms_px)
            projected, depth = view.project(placed.points[source])
            agree = (depth > 0) & (np.linalg.norm(projected - pixels[open_][near], axis=1) <= tolerance)
            if len(near) < HOLDS_MIN_CANDIDATES or agree.mean() >= HOLDS_SHARE:
                confirmed = (open_[near], source, agree)
                links.counts["homography_pairs"] += 1
        if confirmed is None:
            projected, depth = view.project(placed.points)
            projected[depth <= 0] = np.nan
            near, source = _nearest_candidates(pixels[open_], projected, tolerance)
            agree, grazed, rays = _sight(view, placed.points[source], caster)
            links.counts["visibility_rays"] += rays
            links.skipped[open_[near][grazed]] = True
            confirmed = (open_[near], source, agree)
            links.counts["mesh_pairs"] += 1
        index, source, agree = confirmed
        links.matched[index] = True
        links.linked[index[agree]] = True
        links.points[index[agree]] = placed.points[source[agree]]
    return links


class Linker:
    """The links of every image in flight order: each image's covisible earlier images, their placed crack pixels
    (kept until no later image is matched with them), and the SURF features of the ``surf`` mode."""

    def __init__(self, settings: LinkSettings, order: list[str], earlier: dict[str, list[str]],
                 caster: MeshCaster, matcher: SurfMatcher | None = None,
                 oblique: Callable[[np.ndarray, PosedCamera], np.ndarray] | None = None) -> None:
        self.settings = settings
        self._oblique = oblique
        self.order = order
        self.earlier = earlier
        self._caster = caster
        self._matcher = matcher
        self._placed: dict[str, PlacedCrack2D] = {}
        self._last_use, self._drop_at = last_uses(order, earlier)

    def links(self, name: str, view: PosedCamera, pixels: np.ndarray) -> Links:
        """Link image ``name``'s crack ``pixels`` to what its covisible earlier images placed."""
        earlier = [(early, self._placed[early]) for early in self.earlier.get(name, []) if early in self._placed]
        homographies = self._matcher.homographies(name) if self._matcher is not None else {}
        return link_pixels(view, pixels, earlier, self._caster, self.settings, homographies, self._oblique)

    def placed(self, name: str, position: int, placed: PlacedCrack2D) -> None:
        """Image ``name`` (at ``position`` in the flight order) placed ``placed``; forget what no later image needs."""
        if self.settings.mode != "off" and self._last_use.get(name, -1) > position:
            self._placed[name] = placed
        for early in self._drop_at.get(position, []):
            self._placed.pop(early, None)

    def close(self) -> None:
        """End the SURF matching process (the projection is done or failed)."""
        if self._matcher is not None:
            self._matcher.close()
