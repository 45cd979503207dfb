"""The unrolled elevation map: every crack drawn to scale where it is on the structure, coloured by width.

A round structure unrolls to azimuth x height (the horizontal axis in degrees, with arc
metres at the base radius along the top); a box pier to its faces side by side, left to
right seen from outside, in :data:`flightplan.plot.UNROLL` order, so the planner's coverage
grid lines up with it. Crack positions come from their ``polyline_m`` (ENU), converted to
surface coordinates here — a change of coordinates, not a measurement. Each crack is one
:class:`~matplotlib.collections.LineCollection` (main path and branches, each segment
coloured by the reported width there), returned by id so that tests and callers can count
what was drawn. Line widths are symbolic: a 0.3 mm crack cannot be drawn to scale on a page.

Parts of the region not seen by at least two images are shaded: from ``mesh/stats.json``
``coverage`` when the mesh stage gives an unrolled grid of sharp-image counts there
(``{counts: [[...]], extent: [x0, x1, h0, h1], min_images?}`` in this map's axes), else the
plan's predicted coverage (images of the planned stops that see each point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from flightplan.plan import Plan
from flightplan.plot import UNROLL, coverage_grid
from geometry.specs import BoxSpec
from geometry.structures import RoundSpec, face_direction, face_normal, face_point, face_width_m
from reports.rating import WidthClass, crack_class, uniform_width_mm

MAX_LABELLED = 60
"""Crack ids are written on the map up to this many cracks (beyond, the table locates them)."""
MIN_IMAGES = 2
"""A point seen by fewer images than this is not inspected (SfM and the width both need two views)."""


@dataclass
class Coverage:
    """Image counts on the map's grid: (rows, columns) over ``extent`` (x0, x1, h0, h1)."""

    counts: np.ndarray
    extent: tuple[float, float, float, float]
    source: str
    min_images: int = MIN_IMAGES


@dataclass
class SurfaceMap:
    """How ENU points land on the map, and the map's frame."""

    kind: str  # "round", "box" or "azimuth" (structure unknown: azimuth about the origin)
    extent: tuple[float, float, float, float]
    xlabel: str
    structure: RoundSpec | BoxSpec | None = None
    face_edges: list[tuple[float, str]] = field(default_factory=list)
    region_boxes: list[tuple[float, float, float, float]] = field(default_factory=list)
    metres_per_x: float = 1.0
    """Surface metres per horizontal map unit (arc metres per degree at the base radius)."""

    def to_map(self, points: np.ndarray) -> list[np.ndarray]:
        """ENU polyline (n, 3) -> map polylines (m, 2): one piece, or two where it crosses the seam."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        if self.kind == "box":
            return [np.column_stack([self._along_faces(points), points[:, 2]])]
        azimuth = np.degrees(np.unwrap(np.arctan2(points[:, 0], points[:, 1])))
        lo = self.extent[0]
        azimuth -= math.floor((azimuth[0] - lo) / 360.0) * 360.0  # first point in [lo, lo + 360)
        pieces = [np.column_stack([azimuth, points[:, 2]])]
        # Across the seam the part beyond it is drawn again on the other side (the axes clip the rest).
        if azimuth.max() > lo + 360.0:
            pieces.append(np.column_stack([azimuth - 360.0, points[:, 2]]))
        if azimuth.min() < lo:
            pieces.append(np.column_stack([azimuth + 360.0, points[:, 2]]))
        return pieces

    def _along_faces(self, points: np.ndarray) -> np.ndarray:
        spec = self.structure
        assert isinstance(spec, BoxSpec)
        offsets = np.concatenate([[0.0], np.cumsum([face_width_m(spec, f) for f in UNROLL])])
        outward = np.stack([(points - face_point(spec, f, 0.0, 0.0)) @ face_normal(spec, f) for f in UNROLL], 1)
        best = np.argmax(outward, axis=1)  # on a face its signed distance is ~0, every other face's is < 0
        s = np.empty(len(points))
        for index, face in enumerate(UNROLL):
            mask = best == index
            u = (points[mask] - face_point(spec, face, 0.0, 0.0)) @ face_direction(spec, face)
            s[mask] = offsets[index] + np.clip(u, 0.0, face_width_m(spec, face))
        return s


def surface_map(structure: RoundSpec | BoxSpec | None, plan: Plan | None,
                cracks: list[dict[str, Any]]) -> SurfaceMap:
    """The map frame for ``structure`` (the plan's region if there is one, else the whole surface)."""
    region = plan.region if plan is not None else {}
    top = structure.height_m if structure is not None else max(
        [p[2] for c in cracks for p in c["polyline_m"]] + [1.0]) * 1.05
    h0, h1 = region.get("height_m") or (0.0, top)
    if isinstance(structure, BoxSpec):
        widths = [face_width_m(structure, face) for face in UNROLL]
        offsets = np.concatenate([[0.0], np.cumsum(widths)])
        faces = region.get("faces") or list(UNROLL)
        return SurfaceMap("box", (0.0, float(offsets[-1]), 0.0, top), "along the faces (m), left to right seen "
                          "from outside", structure, [(float(offsets[i]), f) for i, f in enumerate(UNROLL)],
                          [(float(offsets[i]), float(offsets[i + 1]), h0, h1) for i, f in enumerate(UNROLL)
                           if f in faces])
    a0, a1 = region.get("azimuth_deg") or (0.0, 360.0)
    radius = structure.base_radius_m if structure is not None else None
    if radius is None:  # no structure: the mean horizontal distance of the cracks from the axis
        xy = np.array([p[:2] for c in cracks for p in c["polyline_m"]]).reshape(-1, 2)
        radius = float(np.mean(np.hypot(xy[:, 0], xy[:, 1]))) if len(xy) else 1.0
    kind = "round" if structure is not None else "azimuth"
    boxes = [(float(a0), float(a1), h0, h1)] if region else []
    margin = 0.0 if a1 - a0 >= 360.0 else min(10.0, 0.05 * (a1 - a0))  # a partial region: show its edges
    return SurfaceMap(kind, (float(a0) - margin, float(a1) + margin, 0.0, top),
                      "azimuth (deg, clockwise from north)", structure, [], boxes,
                      math.radians(1.0) * max(radius, 1e-6))


def plan_coverage(plan: Plan) -> Coverage:
    """The plan's predicted image counts on the unrolled surface (flightplan.plot's grid)."""
    counts, unrolled = coverage_grid(plan)
    return Coverage(counts, unrolled.extent, "planned coverage: fewer than 2 planned images see it")


def mesh_coverage(mesh_stats: dict[str, Any] | None) -> Coverage | None:
    """Observed coverage from ``mesh/stats.json`` when it carries an unrolled grid of sharp-image counts."""
    grid = (mesh_stats or {}).get("coverage")
    if not isinstance(grid, dict) or "counts" not in grid or "extent" not in grid:
        return None
    minimum = int(grid.get("min_images", MIN_IMAGES))
    return Coverage(np.asarray(grid["counts"], dtype=float), tuple(float(v) for v in grid["extent"]),
                    f"seen sharply by fewer than {minimum} images (mesh/stats.json)", minimum)


def _class_norm(classes: list[WidthClass]) -> tuple[ListedColormap, BoundaryNorm]:
    bounds = [0.0] + [c.lower_mm for c in classes[1:]] + [1e9]
    return ListedColormap([c.colour for c in classes]), BoundaryNorm(bounds, len(classes))


def crack_segments(crack: dict[str, Any], frame: SurfaceMap) -> tuple[list[np.ndarray], list[float]]:
    """Map segments (2, 2) of a crack's main path and branches, and the width on each (mean of its ends)."""
    segments: list[np.ndarray] = []
    widths: list[float] = []
    for part in [crack, *crack.get("branches", [])]:
        w = np.asarray(part["widths_mm"], dtype=float)
        seg_w = (w[:-1] + w[1:]) / 2.0
        for piece in frame.to_map(part["polyline_m"]):
            segments.extend(np.stack([piece[:-1], piece[1:]], axis=1))
            widths.extend(seg_w)
    return segments, widths


def draw_elevation_map(ax: Axes, cracks: list[dict[str, Any]], classes: list[WidthClass], gsd_mm: float | None,
                       frame: SurfaceMap, coverage: Coverage | None = None,
                       joints_m: list[float] | None = None,
                       rejected: list[dict[str, Any]] | None = None) -> dict[str, LineCollection]:
    """Draw the map on ``ax``; return each crack's artist by id (one per crack).

    ``rejected``: the candidates the projection's filters removed (``projection/stats.json``), drawn faint
    and dotted beneath the cracks, so an inspector sees what was discarded.
    """
    x0, x1, z0, z1 = frame.extent
    if coverage is not None:
        shade = np.zeros((*coverage.counts.shape, 4))
        shade[coverage.counts < coverage.min_images] = (0.55, 0.55, 0.6, 0.45)
        ax.imshow(shade, origin="lower", extent=coverage.extent, aspect="auto", interpolation="nearest", zorder=1)
    for a, b, c, d in frame.region_boxes:
        ax.plot([a, b, b, a, a], [c, c, d, d, c], color="0.25", linestyle="--", linewidth=0.8, zorder=2)
    for height in joints_m or []:
        ax.axhline(height, color="0.45", linestyle=(0, (6, 3)), linewidth=0.7, zorder=2)
    for position, face in frame.face_edges:
        ax.axvline(position, color="0.2", linewidth=0.6, zorder=2)
        ax.text(position + 0.01 * (x1 - x0), z1, face, va="top", fontsize=7, zorder=5,
                bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0})
    faint = [piece for candidate in rejected or [] for piece in frame.to_map(candidate["polyline_m"])
             if len(piece) > 1]
    if faint:
        ax.add_collection(LineCollection(faint, colors="0.55", linewidths=0.6, linestyles=(0, (1, 1.5)), zorder=3))
    cmap, norm = _class_norm(classes)
    artists: dict[str, LineCollection] = {}
    for crack in cracks:
        segments, widths = crack_segments(crack, frame)
        uniform = uniform_width_mm(crack, classes, gsd_mm)
        if uniform is not None:  # no trustworthy width along it, or the inspector's class: that class throughout
            widths = [uniform] * len(widths)
        number = crack_class(crack, classes, gsd_mm).number
        collection = LineCollection(segments, cmap=cmap, norm=norm, linewidths=0.9 + 0.45 * number,
                                    capstyle="round", joinstyle="round", zorder=4)
        collection.set_array(np.asarray(widths))
        collection.set_gid(crack["id"])
        ax.add_collection(collection)
        artists[crack["id"]] = collection
        if len(cracks) <= MAX_LABELLED:
            first = segments[0][0]
            ax.annotate(crack["id"], first, xytext=(3, 3), textcoords="offset points", fontsize=6, zorder=6,
                        color="0.1")
    ax.set_xlim(x0, x1)
    ax.set_ylim(z0, z1)
    ax.set_xlabel(frame.xlabel, fontsize=8)
    ax.set_ylabel("height (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, color="0.9", linewidth=0.5, zorder=0)
    return artists


def _set_scale(ax: Axes, frame: SurfaceMap, box_aspect: float) -> str:
    """Equal surface scale when it fits the page box, else stretch and say by how much."""
    x0, x1, z0, z1 = frame.extent
    width_m = (x1 - x0) * frame.metres_per_x
    ratio = (z1 - z0) / max(width_m, 1e-9)
    if box_aspect / 4.0 <= ratio <= box_aspect:
        ax.set_aspect(1.0 / frame.metres_per_x)  # one metre of height as long as one metre of arc
        return "drawn to scale (equal horizontal and vertical surface scale)"
    stretch = ratio / box_aspect
    return (f"positions and lengths to scale; vertical scale {1 / stretch:.2g} \u00d7 the horizontal"
            if stretch > 1 else f"positions and lengths to scale; horizontal scale {stretch:.2g} \u00d7 the "
                                f"vertical")


def elevation_figure(cracks: list[dict[str, Any]], classes: list[WidthClass], gsd_mm: float | None,
                     frame: SurfaceMap, coverage: Coverage | None, joints_m: list[float],
                     size_in: tuple[float, float] = (7.2, 8.6),
                     rejected: list[dict[str, Any]] | None = None) -> tuple[Figure, dict[str, LineCollection], str]:
    """The map as a figure with its legend; returns (figure, artists by id, scale note)."""
    box_aspect = size_in[1] / size_in[0] * 0.9
    x0, x1, z0, z1 = frame.extent
    ratio = (z1 - z0) / max((x1 - x0) * frame.metres_per_x, 1e-9)
    if box_aspect / 4.0 <= ratio <= box_aspect:  # to scale: no taller than the map needs
        size_in = (size_in[0], min(size_in[1], size_in[0] * ratio * 0.92 + 1.9))
    fig = Figure(figsize=size_in, dpi=100, layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    artists = draw_elevation_map(ax, cracks, classes, gsd_mm, frame, coverage, joints_m, rejected)
    note = _set_scale(ax, frame, box_aspect)
    if frame.kind != "box":
        top = ax.secondary_xaxis("top", functions=(lambda a: (a - frame.extent[0]) * frame.metres_per_x,
                                                   lambda s: s / frame.metres_per_x + frame.extent[0]))
        top.set_xlabel("arc length at the base radius (m)", fontsize=8)
        top.tick_params(labelsize=7)
    handles: list[Any] = [Line2D([], [], color=c.colour, linewidth=0.9 + 0.45 * c.number,
                                 label=f"class {c.number}: {c.label}") for c in classes]
    if coverage is not None:
        handles.append(Patch(facecolor=(0.55, 0.55, 0.6, 0.45), label=f"not inspected ({coverage.source})"))
    if joints_m:
        handles.append(Line2D([], [], color="0.45", linestyle=(0, (6, 3)), linewidth=0.7, label="joint"))
    if frame.region_boxes:
        handles.append(Line2D([], [], color="0.25", linestyle="--", linewidth=0.8, label="inspection region"))
    if rejected:
        handles.append(Line2D([], [], color="0.55", linestyle=(0, (1, 1.5)), linewidth=0.6,
                              label="rejected candidate (see Method and quality)"))
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=7, frameon=False)
    return fig, artists, note
