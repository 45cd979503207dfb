"""The photo texture of model.glb's mesh, from the registered images.

Steps (:func:`texture_mesh`):

1. UV atlas: xatlas, fed the mesh in spatial patches of about ``PATCH_FACES`` faces (cells of a
   3-D grid). xatlas' chart growing and parametrisation grow faster than linearly with a chart's
   size: on the demo's noisy 200k-triangle MVS mesh one piece took ~150 s, 300-face patches ~6 s,
   packing included. Patch borders are only extra chart seams. Charts are packed at about one
   texel per GSD, fewer where the atlas would exceed ``max_px`` on a side.
2. Texels: each triangle is filled in UV space (``cv2.fillConvexPoly`` with the face's index,
   sub-texel precision); a texel's 3-D point is the barycentric interpolation of its face.
3. Views: each vertex scores every view by cos(incidence) / distance, where the vertex is in front
   of the camera, inside the image (``EDGE_MARGIN_PX``), less oblique than ``GRAZING_LIMIT_DEG`` and
   not behind a nearer surface of a coarse depth buffer (a crude occlusion test; on convex towers
   and piers back-face rejection does most). Each vertex keeps its ``BLENDED_VIEWS`` best views,
   weighted by how much their score exceeds the next best one's, so that a view's weight goes to
   zero before it drops out of the set. A texel's weight for a view is the barycentric
   interpolation of its face's vertex weights: weights are continuous over the surface, chart
   seams included, so view changes blend instead of stepping.
4. Colours: each image is read once and sampled bilinearly (``cv2.remap``) at the texels that
   weigh it; texels no image sees stay grey; colours are bled ``ATLAS_PADDING`` texels past the
   charts, and the rest of the atlas is filled from the charts by push-pull, so that bilinear
   filtering and mip-maps do not pick up a background colour.

Pixels follow COLMAP (centre of the top-left pixel at (0.5, 0.5)); an image file of another size
than its camera (frames written smaller or larger than SfM saw them) is sampled scaled. UVs follow
glTF: (0, 0) is the top-left corner of the image, v grows downwards.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import xatlas

from core.images import imread

log = logging.getLogger("towerscan.report")

PATCH_FACES = 300
"""Faces per piece handed to xatlas (see the module's docstring for why the mesh is cut)."""
ATLAS_PADDING = 2
"""Texels between charts in the atlas, filled with the chart's edge colours."""
ATLAS_UTILISATION = 0.65
"""Share of the atlas xatlas' charts are expected to cover, to size the first packing."""
BLENDED_VIEWS = 3
"""Best views per vertex that share its colour."""
GRAZING_LIMIT_DEG = 75.0
"""A view more oblique than this to a vertex's normal does not texture it."""
EDGE_MARGIN_PX = 2.0
"""A vertex closer than this to an image's border is not textured from that image."""
DEPTH_CELL_PX = 16
"""Cell of the coarse depth buffer of the occlusion test, in pixels of the camera."""
DEPTH_TOLERANCE = 0.05
"""A vertex deeper than its depth-buffer cell's nearest vertex by more than this share is occluded."""
JPEG_QUALITY = 90
UNSEEN_GREY = 184
"""Colour of texels no image sees (the untextured model's grey)."""
_SUBPIXEL_BITS = 4
_REMAP_COLUMNS = 4096
"""cv2.remap takes maps under 32767 texels a side: point lists are folded into rows of this length."""


class View(Protocol):
    """A registered camera as the texture needs it (``projection.raycast.PosedCamera`` is one)."""

    @property
    def centre(self) -> np.ndarray: ...

    @property
    def size(self) -> tuple[int, int]: ...

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class Texture:
    """A UV-unwrapped copy of a mesh and its photo texture."""

    vertex_source: np.ndarray
    """(m,) index of each unwrapped vertex into the mesh's vertices (xatlas' vmapping)."""
    faces: np.ndarray
    """(f, 3) triangles over the unwrapped vertices, the mesh's triangles in another order."""
    uv: np.ndarray
    """(m, 2) float32 texture coordinates, glTF's: (0, 0) top-left, v down, in [0, 1]."""
    jpeg: bytes
    """The atlas image, JPEG."""
    size: tuple[int, int]
    """(width, height) of the atlas in texels."""
    texel_mm: float
    """Edge of a texel on the surface, in millimetres."""
    views_used: int
    """Images that contributed to the texture."""


def texture_mesh(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, views: dict[str, View],
                 image_path: Callable[[str], Path | None], gsd_mm: float | None, max_px: int) -> Texture | None:
    """The photo texture of a mesh (ENU metres; ``normals`` per vertex) from ``views`` by image name.

    ``image_path`` finds a view's image file; texels are about ``gsd_mm`` on the surface (fewer when the
    atlas would exceed ``max_px`` on a side, or when there is no GSD). None when no view has an image.
    """
    start = time.perf_counter()
    named = [(view, path) for name, view in sorted(views.items()) if (path := image_path(name)) is not None]
    if not named or len(faces) == 0:
        return None
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    vertex_source, atlas_faces, uv, size, texel_m = unwrap(vertices, faces, gsd_mm, max_px)
    unwrapped = time.perf_counter()
    texels = _rasterise(uv * np.array(size), atlas_faces, size)
    weights = _vertex_weights(vertices, normals, [view for view, _ in named])
    colours = np.zeros((len(texels.flat), 3), np.float32)
    weight_sums = np.zeros(len(texels.flat), np.float32)
    used = 0
    corners = vertex_source[atlas_faces]
    for column, (view, path) in enumerate(named):
        used += _sample_view(view, path, weights[:, column], corners, vertices, texels, colours, weight_sums)
    image = _atlas_image(texels, colours, weight_sums, size)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("cv2 could not encode the texture as JPEG")
    log.info("report: texture %dx%d (%.2f mm/texel) from %d image(s): unwrap %.1f s, colours %.1f s", *size,
             texel_m * 1000, used, unwrapped - start, time.perf_counter() - unwrapped)
    return Texture(vertex_source, atlas_faces, uv.astype(np.float32), jpeg.tobytes(), size, texel_m * 1000, used)


def unwrap(vertices: np.ndarray, faces: np.ndarray, gsd_mm: float | None,
           max_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int], float]:
    """UV atlas of a mesh: (vertex_source, faces, uv in [0, 1], (width, height), texel edge in metres)."""
    area = float(np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                         vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1).sum() / 2)
    fitting_m = math.sqrt(max(area, 1e-12) / ATLAS_UTILISATION) / max_px
    texel_m = max(gsd_mm / 1000.0, fitting_m) if gsd_mm else fitting_m
    patches = _patches(vertices, faces, area)
    for _ in range(3):
        atlas = xatlas.Atlas()
        for patch_vertices, patch_faces in patches:
            atlas.add_mesh(vertices[patch_vertices].astype(np.float32), patch_faces.astype(np.uint32))
        pack = xatlas.PackOptions()
        pack.texels_per_unit = 1.0 / texel_m
        pack.padding = ATLAS_PADDING
        pack.blockAlign = True  # much faster packing, for a few % of the atlas
        atlas.generate(xatlas.ChartOptions(), pack)
        longest = max(atlas.width, atlas.height)
        if longest <= max_px:
            break
        texel_m *= longest / max_px * 1.02  # the charts did not pack as densely as guessed: coarser texels
    # Should three packings still overflow (they shrink the charts each time), the atlas is drawn at
    # max_px: the UVs are relative, so only the texel size grows.
    size = (min(atlas.width, max_px), min(atlas.height, max_px))
    sources, all_faces, all_uv = [], [], []
    offset = 0
    for index, (patch_vertices, _) in enumerate(patches):
        vmapping, indices, uvs = atlas[index]
        sources.append(patch_vertices[vmapping])
        all_faces.append(indices.astype(np.int64) + offset)
        all_uv.append(uvs)
        offset += len(vmapping)
    return np.concatenate(sources), np.vstack(all_faces), np.vstack(all_uv).astype(float), size, texel_m


def _patches(vertices: np.ndarray, faces: np.ndarray, area: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The mesh cut by a 3-D grid into pieces of about ``PATCH_FACES`` faces: (vertex ids, local faces) each."""
    centroids = vertices[faces].mean(axis=1)
    # A surface crossing a cube of edge c has about c^2 of area in it: PATCH_FACES mean-sized faces.
    cell = math.sqrt(max(area, 1e-12) * PATCH_FACES / len(faces))
    keys = np.floor((centroids - centroids.min(axis=0)) / max(cell, 1e-9)).astype(np.int64)
    _, label = np.unique(keys, axis=0, return_inverse=True)
    order = np.argsort(label.ravel(), kind="stable")
    bounds = np.flatnonzero(np.diff(label.ravel()[order])) + 1
    patches = []
    for members in np.split(order, bounds):
        used, local = np.unique(faces[members], return_inverse=True)
        patches.append((used, local.reshape(-1, 3)))
    return patches


@dataclass(frozen=True)
class _Texels:
    """The atlas' covered texels, sorted by face."""

    flat: np.ndarray
    """(n,) int64 index of each texel in the row-major atlas."""
    face: np.ndarray
    """(n,) int32 face (into the atlas' faces) of each texel."""
    barycentric: np.ndarray
    """(n, 2) float32 weights of the face's second and third corner."""
    starts: np.ndarray
    """(f + 1,) the texels of face i are [starts[i], starts[i + 1])."""


def _rasterise(uv_px: np.ndarray, faces: np.ndarray, size: tuple[int, int]) -> _Texels:
    """Which face covers each texel, and where in it (texel centres at +0.5, as the UVs count)."""
    width, height = size
    owner = np.full((height, width), -1, np.int32)
    corners = uv_px[faces]  # (f, 3, 2)
    fixed = np.round((corners - 0.5) * (1 << _SUBPIXEL_BITS)).astype(np.int32)  # cv2: pixel centres at integers
    # One call per triangle: cv2 fills a polygon with one value, and this is the fastest vectorised-enough
    # fill found (~1 s for 200k triangles); the texels themselves are never looped over.
    for face, triangle in enumerate(fixed):
        cv2.fillConvexPoly(owner, triangle, face, cv2.LINE_8, _SUBPIXEL_BITS)
    flat = np.flatnonzero(owner.ravel() >= 0)
    face = owner.ravel()[flat]
    order = np.argsort(face, kind="stable")
    flat, face = flat[order], face[order]
    centres = np.column_stack([flat % width, flat // width]) + 0.5
    a, b, c = corners[face, 0], corners[face, 1], corners[face, 2]
    e1, e2, p = b - a, c - a, centres - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > 1e-12, det, 1e-12)
    w1 = (p[:, 0] * e2[:, 1] - p[:, 1] * e2[:, 0]) / det
    w2 = (e1[:, 0] * p[:, 1] - e1[:, 1] * p[:, 0]) / det
    # Texels the fill took at a triangle's rim lie slightly outside it: clamp them onto the face.
    w1, w2 = np.clip(w1, 0.0, 1.0), np.clip(w2, 0.0, 1.0)
    excess = np.maximum(w1 + w2, 1.0)
    barycentric = np.column_stack([w1 / excess, w2 / excess]).astype(np.float32)
    starts = np.searchsorted(face, np.arange(len(faces) + 1))
    return _Texels(flat, face, barycentric, starts)


def _vertex_weights(vertices: np.ndarray, normals: np.ndarray, views: list[View]) -> np.ndarray:
    """(n, views) float32 blending weight of each view at each vertex (zero outside its best views)."""
    normals = np.asarray(normals, dtype=float)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    scores = np.zeros((len(vertices), len(views) + BLENDED_VIEWS), np.float32)  # zero columns: fewer views
    least_cos = math.cos(math.radians(GRAZING_LIMIT_DEG))
    for column, view in enumerate(views):
        xy, depth = view.project(vertices)
        width, height = view.size
        to_camera = np.asarray(view.centre, dtype=float) - vertices
        distance = np.linalg.norm(to_camera, axis=1)
        cos = np.einsum("ij,ij->i", normals, to_camera) / np.maximum(distance, 1e-12)
        with np.errstate(invalid="ignore"):
            inside = ((depth > 0) & (xy[:, 0] >= EDGE_MARGIN_PX) & (xy[:, 0] < width - EDGE_MARGIN_PX)
                      & (xy[:, 1] >= EDGE_MARGIN_PX) & (xy[:, 1] < height - EDGE_MARGIN_PX))
        seen = np.flatnonzero(inside)
        cells = (xy[seen, 1] // DEPTH_CELL_PX).astype(np.int64) * (width // DEPTH_CELL_PX + 1) + (
            xy[seen, 0] // DEPTH_CELL_PX).astype(np.int64)
        nearest = np.full(int(cells.max(initial=0)) + 1, np.inf)
        np.minimum.at(nearest, cells, depth[seen])
        visible = depth[seen] <= nearest[cells] * (1.0 + DEPTH_TOLERANCE)
        good = seen[visible & (cos[seen] > least_cos)]
        scores[good, column] = cos[good] / distance[good]
    best = np.argsort(-scores, axis=1)[:, :BLENDED_VIEWS + 1]
    best_scores = np.take_along_axis(scores, best, axis=1)
    weights = np.zeros_like(scores)
    rows = np.arange(len(vertices))[:, None]
    weights[rows, best[:, :BLENDED_VIEWS]] = best_scores[:, :BLENDED_VIEWS] - best_scores[:, BLENDED_VIEWS:]
    return weights[:, :len(views)]


def _sample_view(view: View, path: Path, vertex_weight: np.ndarray, corners: np.ndarray, vertices: np.ndarray,
                 texels: _Texels, colours: np.ndarray, weight_sums: np.ndarray) -> bool:
    """Add one image's weighted colours to the texels it weighs; True when it contributed."""
    faces = np.flatnonzero(vertex_weight[corners].max(axis=1) > 0)
    counts = texels.starts[faces + 1] - texels.starts[faces]
    faces, counts = faces[counts > 0], counts[counts > 0]
    if not len(faces):
        return False
    image = imread(path, cv2.IMREAD_COLOR)
    if image is None:
        log.warning("report: texture: cannot read %s; skipped", path)
        return False
    # Texel ids of these faces' ranges, without a loop: a running index restarted at each range.
    first = np.repeat(texels.starts[faces] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    index = first + np.arange(counts.sum())
    face = texels.face[index]
    b = texels.barycentric[index].astype(float)
    a = 1.0 - b[:, 0] - b[:, 1]
    tri = corners[face]
    points = (a[:, None] * vertices[tri[:, 0]] + b[:, :1] * vertices[tri[:, 1]] + b[:, 1:] * vertices[tri[:, 2]])
    weight = (a * vertex_weight[tri[:, 0]] + b[:, 0] * vertex_weight[tri[:, 1]]
              + b[:, 1] * vertex_weight[tri[:, 2]]).astype(np.float32)
    xy, depth = view.project(points)
    width, height = view.size
    scale = np.array([image.shape[1] / width, image.shape[0] / height])
    map_xy = (xy * scale - 0.5).astype(np.float32)  # COLMAP's +0.5 pixel centres to cv2's integer ones
    with np.errstate(invalid="ignore"):
        inside = ((depth > 0) & (map_xy[:, 0] >= 0) & (map_xy[:, 0] <= image.shape[1] - 1)
                  & (map_xy[:, 1] >= 0) & (map_xy[:, 1] <= image.shape[0] - 1))
    weight[~inside] = 0.0
    map_xy[~inside] = 0.0
    samples = _remap(image, map_xy)
    colours[index] += samples * weight[:, None]
    weight_sums[index] += weight
    return bool(np.any(weight > 0))


def _remap(image: np.ndarray, map_xy: np.ndarray) -> np.ndarray:
    """Bilinear samples (n, 3) float32 of ``image`` at cv2 pixel coordinates ``map_xy`` (n, 2)."""
    n = len(map_xy)
    rows = -(-n // _REMAP_COLUMNS)
    folded = np.zeros((rows * _REMAP_COLUMNS, 2), np.float32)
    folded[:n] = map_xy
    folded = folded.reshape(rows, _REMAP_COLUMNS, 2)
    sampled = cv2.remap(image, folded[..., 0], folded[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return sampled.reshape(-1, 3)[:n].astype(np.float32)


def _atlas_image(texels: _Texels, colours: np.ndarray, weight_sums: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The atlas (height, width, 3) uint8 BGR: weighted mean colours, grey where unseen, bled past the charts."""
    width, height = size
    seen = weight_sums > 0
    colours[seen] /= weight_sums[seen, None]
    colours[~seen] = UNSEEN_GREY
    image = np.zeros((height * width, 3), np.float32)
    image[texels.flat] = colours
    filled = np.zeros(height * width, np.float32)
    filled[texels.flat] = 1.0
    image, filled = image.reshape(height, width, 3), filled.reshape(height, width)
    for _ in range(ATLAS_PADDING):
        # Each pass gives the empty texels next to filled ones the mean of their filled neighbours.
        total = cv2.boxFilter(image * filled[..., None], -1, (3, 3), normalize=False)
        count = cv2.boxFilter(filled, -1, (3, 3), normalize=False)
        grow = (filled == 0) & (count > 0)
        image[grow] = total[grow] / count[grow, None]
        filled[grow] = 1.0
    return np.clip(_push_pull(image, filled) + 0.5, 0, 255).astype(np.uint8)


def _push_pull(image: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """``image`` with its empty texels (``filled`` 0) given the colours of the nearest charts, smoothly.

    The viewer's mip-maps average texels far past ``ATLAS_PADDING``: with a flat background between
    charts, every patch border shows as a light line on the model seen from afar. Push-pull (Gortler
    et al. 1996, "The Lumigraph", section 3.4) fills the background from a pyramid of weighted means,
    so that each coarser level averages chart colours only.
    """
    if not filled.any():
        return np.full_like(image, UNSEEN_GREY)
    levels = [(image * filled[..., None], filled)]
    while max(levels[-1][1].shape) > 1:
        weighted, weight = levels[-1]
        half = (max(1, (weight.shape[1] + 1) // 2), max(1, (weight.shape[0] + 1) // 2))
        levels.append((cv2.resize(weighted, half, interpolation=cv2.INTER_AREA),
                       cv2.resize(weight, half, interpolation=cv2.INTER_AREA)))
    weighted, weight = levels[-1]
    colour = weighted / np.maximum(weight, 1e-12)[..., None]
    for weighted, weight in reversed(levels[:-1]):
        coarse = cv2.resize(colour, (weight.shape[1], weight.shape[0]), interpolation=cv2.INTER_LINEAR)
        share = np.minimum(weight, 1.0)[..., None]
        colour = weighted / np.maximum(weight, 1e-12)[..., None] * share + coarse * (1.0 - share)
    return np.where(filled[..., None] > 0, image, colour)
