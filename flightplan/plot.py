"""``plan.png``: the route around the structure, and the coverage it buys.

Left: a 3D view of the structure (and keep-outs), the route coloured by battery, stops and
transit points, and a short tick along each camera's viewing direction. Right: the surface
unrolled (azimuth x height on a round structure; faces side by side, left to right seen from
outside, on a box) with each image's footprint (``plan.derived.footprint_m``) and, per
surface point, how many stops' images see it. Visibility is exact for these convex shapes: a
point is seen when it projects inside the pinhole frame and its outward normal faces the camera.

Drawn on a bare :class:`matplotlib.figure.Figure` (Agg), never through pyplot, so it changes
no global backend state and is safe in worker processes. Big plans are subsampled for drawing
(not for the counts), which keeps a 1000-waypoint plan under 2 s.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D
from mpl_toolkits.mplot3d.art3d import Line3DCollection
from pydantic import TypeAdapter

from core.atomic import write_bytes_atomic
from flightplan.plan import Plan, Waypoint
from geometry import imaging
from geometry.camera import Camera
from geometry.specs import BoxSpec, KeepOut, StructureSpec
from geometry.structures import (
    FACES,
    RoundSpec,
    cone_half_angle,
    face_direction,
    face_normal,
    face_point,
    face_width_m,
    radius_at,
    round_normal,
    round_point,
)

# Faces in unrolling order: u runs left to right seen from outside, i.e. anticlockwise from
# above, so the right edge of each face is the left edge of the next (flightplan.routes.WALK).
UNROLL = ("north", "west", "south", "east")
MAX_TICKS = 400
"""Heading ticks and footprint outlines drawn at most (the rest are subsampled away)."""
COVERAGE_WORK = 3.0e7
"""Point x camera visibility tests per plot, which sets the coverage grid's resolution."""


def _colours(count: int) -> list[tuple[float, float, float, float]]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(count)]


def viewing_directions(waypoints: list[Waypoint]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, right and up unit vectors (N, 3) in ENU of cameras at heading / gimbal pitch.

    Heading clockwise from north, pitch positive up: forward = (sin h cos p, cos h cos p, sin p);
    right is horizontal (no roll), up = right x forward.
    """
    heading = np.radians([float(wp.heading_deg) for wp in waypoints])
    pitch = np.radians([float(wp.gimbal_pitch_deg) for wp in waypoints])
    forward = np.stack([np.sin(heading) * np.cos(pitch), np.cos(heading) * np.cos(pitch), np.sin(pitch)], axis=-1)
    right = np.stack([np.cos(heading), -np.sin(heading), np.zeros_like(heading)], axis=-1)
    return forward, right, np.cross(right, forward)


def _tiles(count: int, grid_shape: tuple[int, int] | None, size: int = 6) -> np.ndarray:
    """Indices of the points in square tiles of ``size`` x ``size`` grid cells (-1 pads partial tiles).

    Without a grid shape, consecutive points form the tiles (still correct, culls less well).
    """
    if grid_shape is None:
        flat = np.arange(count)
        return np.pad(flat, (0, -count % (size * size)), constant_values=-1).reshape(-1, size * size)
    rows, columns = grid_shape
    flat = np.arange(rows * columns).reshape(rows, columns)
    padded = np.pad(flat, ((0, -rows % size), (0, -columns % size)), constant_values=-1)
    tile_rows, tile_columns = padded.shape[0] // size, padded.shape[1] // size
    return padded.reshape(tile_rows, size, tile_columns, size).transpose(0, 2, 1, 3).reshape(-1, size * size)


def visible_counts(points: np.ndarray, normals: np.ndarray, waypoints: list[Waypoint], camera: Camera,
                   grid_shape: tuple[int, int] | None = None) -> np.ndarray:
    """How many of ``waypoints`` see each surface point (M, 3) with outward ``normals`` (M, 3).

    Exact per point: inside the pinhole frame and facing the camera. To stay fast with a
    thousand cameras, points are grouped in tiles (``grid_shape``: the points are a row-major
    grid) and a tile is tested point by point only for the cameras whose frame pyramid its
    bounding sphere reaches and which some of its normals may face.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    if not waypoints or not len(points):
        return np.zeros(len(points), dtype=np.int64)
    centres = np.array([[wp.x, wp.y, wp.z] for wp in waypoints], dtype=float)
    forward, right, up = viewing_directions(waypoints)
    tan_x, tan_y = math.tan(camera.half_fov_x_rad), math.tan(camera.half_fov_y_rad)

    tiles = _tiles(len(points), grid_shape)
    valid = tiles >= 0
    members = points[np.where(valid, tiles, 0)]
    tile_centre = (members * valid[..., None]).sum(axis=1) / valid.sum(axis=1)[:, None]
    tile_radius = np.where(valid, np.linalg.norm(members - tile_centre[:, None, :], axis=-1), 0.0).max(axis=1)

    # Conservative camera x tile test with each tile's bounding sphere (radius r): the sphere must
    # reach inside the four side planes of the frame's pyramid (the signed distance to the plane
    # |x| = z tan is (|x| - z tan) / sqrt(1 + tan^2)), and some normal of the tile may face the
    # camera: for P in the tile, (C - P).n_P <= (C - c).n_mean + r + (|C - c| + r) |n_P - n_mean|.
    normal_tiles = normals[np.where(valid, tiles, 0)]
    mean_normal = (normal_tiles * valid[..., None]).sum(axis=1)
    mean_normal /= np.maximum(np.linalg.norm(mean_normal, axis=-1, keepdims=True), 1e-12)
    spread = np.where(valid, np.linalg.norm(normal_tiles - mean_normal[:, None, :], axis=-1), 0.0).max(axis=1)
    to_tile = tile_centre[None, :, :] - centres[:, None, :]  # (K, T, 3)
    r = tile_radius[None, :]
    z = np.einsum("kti,ki->kt", to_tile, forward)
    x = np.abs(np.einsum("kti,ki->kt", to_tile, right))
    y = np.abs(np.einsum("kti,ki->kt", to_tile, up))
    in_frame = ((z >= -r) & (x - z * tan_x <= r * math.hypot(1.0, tan_x))
                & (y - z * tan_y <= r * math.hypot(1.0, tan_y)))
    distance = np.linalg.norm(to_tile, axis=-1)
    may_face = -np.einsum("kti,ti->kt", to_tile, mean_normal) + r + (distance + r) * spread[None, :] > 0.0
    cam, tile = np.nonzero(in_frame & may_face)

    # Exact test, tile by tile (contiguous blocks gather faster than single points).
    d = members[tile] - centres[cam][:, None, :]  # (candidates, tile size, 3)
    z = np.einsum("csi,ci->cs", d, forward[cam])
    x = np.einsum("csi,ci->cs", d, right[cam])
    y = np.einsum("csi,ci->cs", d, up[cam])
    facing = np.einsum("csi,csi->cs", d, normal_tiles[tile]) < 0.0  # the normal points back at the camera
    seen = (z > 1e-6) & (np.abs(x) <= z * tan_x) & (np.abs(y) <= z * tan_y) & facing & valid[tile]
    return np.bincount(tiles[tile][seen], minlength=len(points))


@dataclass(frozen=True)
class Unrolled:
    """A grid of surface samples and how to read it: horizontal axis (deg or m), height (m)."""

    points: np.ndarray
    normals: np.ndarray
    shape: tuple[int, int]
    extent: tuple[float, float, float, float]
    xlabel: str
    region_boxes: list[tuple[float, float, float, float]]
    face_edges: list[tuple[float, str]]


def _grid_size(width: float, height: float, cameras: int) -> tuple[int, int]:
    """(columns, rows) of the sample grid: square-ish cells, total set by :data:`COVERAGE_WORK`."""
    total = int(np.clip(COVERAGE_WORK / max(cameras, 1), 4000, 60000))
    columns = max(8, int(round(math.sqrt(total * width / max(height, 1e-9)))))
    return columns, max(8, total // columns)


def _height_window(plan: Plan, spec_height: float, footprint_h: float) -> tuple[float, float]:
    h0, h1 = plan.region.get("height_m") or (0.0, spec_height)
    return max(0.0, h0 - footprint_h), min(spec_height, h1 + footprint_h)


def _unroll_round(spec: RoundSpec, plan: Plan, cameras: int) -> Unrolled:
    footprint_w, footprint_h = (float(v) for v in plan.derived.footprint_m)
    a0, a1 = plan.region.get("azimuth_deg") or (0.0, 360.0)
    if a1 - a0 >= 360.0 - 1e-9:
        lo, hi = a0, a0 + 360.0
    else:
        margin = min(60.0, math.degrees(footprint_w / max(spec.base_radius_m, 1e-9)))
        lo, hi = a0 - margin, a1 + margin
    z0, z1 = _height_window(plan, spec.height_m, footprint_h)
    # Sample density in metres along the arc, so cells are about square on the surface.
    columns, rows = _grid_size(math.radians(hi - lo) * spec.base_radius_m, z1 - z0, cameras)
    az = lo + (np.arange(columns) + 0.5) * (hi - lo) / columns
    h = z0 + (np.arange(rows) + 0.5) * (z1 - z0) / rows
    azimuth, height = np.meshgrid(az, h)
    points = round_point(spec, azimuth, height).reshape(-1, 3)
    normals = np.broadcast_to(round_normal(spec, azimuth), (*azimuth.shape, 3)).reshape(-1, 3)
    r0, r1 = plan.region.get("height_m") or (0.0, spec.height_m)
    return Unrolled(points, normals, (rows, columns), (lo, hi, z0, z1), "azimuth (deg, clockwise from north)",
                    [(a0, a1, r0, r1)], [])


def _unroll_box(spec: BoxSpec, plan: Plan, cameras: int) -> Unrolled:
    _, footprint_h = (float(v) for v in plan.derived.footprint_m)
    widths = [face_width_m(spec, face) for face in UNROLL]
    offsets = np.concatenate([[0.0], np.cumsum(widths)])
    z0, z1 = _height_window(plan, spec.height_m, footprint_h)
    columns, rows = _grid_size(float(offsets[-1]), z1 - z0, cameras)
    s = (np.arange(columns) + 0.5) * offsets[-1] / columns
    h = z0 + (np.arange(rows) + 0.5) * (z1 - z0) / rows
    face_index = np.clip(np.searchsorted(offsets, s, side="right") - 1, 0, 3)
    points = np.empty((rows, columns, 3))
    normals = np.empty((rows, columns, 3))
    for index, face in enumerate(UNROLL):
        mask = face_index == index
        u = s[mask] - offsets[index]
        uu, hh = np.meshgrid(u, h)
        points[:, mask] = face_point(spec, face, uu, hh)
        normals[:, mask] = face_normal(spec, face)
    faces = plan.region.get("faces") or list(FACES)
    r0, r1 = plan.region.get("height_m") or (0.0, spec.height_m)
    boxes = [(float(offsets[i]), float(offsets[i + 1]), r0, r1) for i, face in enumerate(UNROLL) if face in faces]
    edges = [(float(offsets[i]), face) for i, face in enumerate(UNROLL)]
    return Unrolled(points.reshape(-1, 3), normals.reshape(-1, 3), (rows, columns),
                    (0.0, float(offsets[-1]), z0, z1), "along the faces (m), left to right seen from outside",
                    boxes, edges)


def _target_of(wp: Waypoint, forward: np.ndarray, standoff: float) -> np.ndarray:
    if wp.target is not None:
        return np.asarray(wp.target, dtype=float)
    return np.array([wp.x, wp.y, wp.z]) + standoff * forward


def _footprints_round(spec: RoundSpec, plan: Plan, targets: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """Footprint rectangles (N, 4, 2) in azimuth x height: the exact arc (geometry) x footprint height."""
    footprint_h = float(plan.derived.footprint_m[1])
    standoff = float(plan.derived.standoff_m)
    beta = cone_half_angle(spec)
    half_fov_x = plan.camera.half_fov_x_rad
    lo = window[0]
    boxes = []
    for x, y, z in targets:
        azimuth = (math.degrees(math.atan2(x, y)) - lo) % 360.0 + lo
        radius = imaging.circumferential_radius_of_curvature_m(float(radius_at(spec, z)), beta)
        half = math.degrees(imaging.circle_coverage_half_angle_rad(radius, standoff, half_fov_x))
        half_h = footprint_h * math.cos(beta) / 2.0
        boxes.append([(azimuth - half, z - half_h), (azimuth + half, z - half_h),
                      (azimuth + half, z + half_h), (azimuth - half, z + half_h)])
    return np.array(boxes).reshape(-1, 4, 2)


def _footprints_box(spec: BoxSpec, plan: Plan, targets: np.ndarray) -> np.ndarray:
    """Footprint rectangles (N, 4, 2) along the unrolled faces, centred on each target."""
    footprint_w, footprint_h = (float(v) for v in plan.derived.footprint_m)
    offsets = np.concatenate([[0.0], np.cumsum([face_width_m(spec, face) for face in UNROLL])])
    region_faces = plan.region.get("faces") or list(FACES)
    boxes = []
    for target in targets:
        candidates = []
        for index, face in enumerate(UNROLL):
            d = target - face_point(spec, face, 0.0, 0.0)
            u = float(d @ face_direction(spec, face))
            if abs(float(d @ face_normal(spec, face))) < 1e-3 and -1e-6 <= u <= face_width_m(spec, face) + 1e-6:
                # An edge target lies on two faces; draw it on a region face, so the east face's right
                # edge does not wrap round to the north face's left edge at the far end of the strip.
                candidates.append((face not in region_faces, float(offsets[index]) + u))
        if not candidates:
            continue
        s = min(candidates)[1]
        z = float(target[2])
        boxes.append([(s - footprint_w / 2, z - footprint_h / 2), (s + footprint_w / 2, z - footprint_h / 2),
                      (s + footprint_w / 2, z + footprint_h / 2), (s - footprint_w / 2, z + footprint_h / 2)])
    return np.array(boxes).reshape(-1, 4, 2)


def _every(count: int, limit: int) -> int:
    return max(1, math.ceil(count / limit))


def _draw_structure_3d(ax: Axes3D, spec: RoundSpec | BoxSpec) -> None:
    if isinstance(spec, BoxSpec):
        for face in FACES:
            width = face_width_m(spec, face)
            corners = face_point(spec, face, np.array([0.0, width, width, 0.0, 0.0]),
                                 np.array([0.0, 0.0, spec.height_m, spec.height_m, 0.0]))
            ax.plot(corners[:, 0], corners[:, 1], corners[:, 2], color="0.45", linewidth=0.8)
        return
    azimuth = np.linspace(0.0, 360.0, 73)
    for height in np.linspace(0.0, spec.height_m, 5):
        ring = round_point(spec, azimuth, np.full_like(azimuth, height))
        ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color="0.6", linewidth=0.6)
    for a in np.arange(0.0, 360.0, 30.0):
        line = round_point(spec, np.array([a, a]), np.array([0.0, spec.height_m]))
        ax.plot(line[:, 0], line[:, 1], line[:, 2], color="0.6", linewidth=0.6)


def _draw_keep_outs_3d(ax: Axes3D, keep_outs: list[KeepOut]) -> None:
    t = np.linspace(0.0, 2.0 * math.pi, 49)
    for keep_out in keep_outs:
        cx, cy, cz = keep_out.centre_m
        r = keep_out.radius_m
        if keep_out.type == "sphere":
            rings = [(cx + r * np.cos(t), cy + r * np.sin(t), np.full_like(t, cz)),
                     (cx + r * np.cos(t), np.full_like(t, cy), cz + r * np.sin(t)),
                     (np.full_like(t, cx), cy + r * np.cos(t), cz + r * np.sin(t))]
        else:
            half = (keep_out.height_m or 0.0) / 2.0
            rings = [(cx + r * np.cos(t), cy + r * np.sin(t), np.full_like(t, cz + dz)) for dz in (-half, half)]
        for x, y, z in rings:
            ax.plot(x, y, z, color="tab:red", linewidth=0.7, alpha=0.7)


def _draw_route_3d(ax: Axes3D, plan: Plan, spec: RoundSpec | BoxSpec, keep_outs: list[KeepOut]) -> None:
    waypoints = plan.waypoints
    positions = np.array([[wp.x, wp.y, wp.z] for wp in waypoints], dtype=float).reshape(-1, 3)
    batteries = sorted({wp.battery for wp in waypoints})
    colours = dict(zip(batteries, _colours(len(batteries)), strict=True))
    _draw_structure_3d(ax, spec)
    _draw_keep_outs_3d(ax, keep_outs)
    for battery in batteries:
        index = np.array([i for i, wp in enumerate(waypoints) if wp.battery == battery])
        ax.plot(*positions[index].T, color=colours[battery], linewidth=1.0, label=f"battery {battery}")
        shooting = [i for i in index if waypoints[i].shots > 0]
        transit = [i for i in index if waypoints[i].shots == 0]
        if shooting:
            ax.scatter(*positions[shooting].T, color=colours[battery], s=6, depthshade=False)
        if transit:
            ax.scatter(*positions[transit].T, color=colours[battery], s=10, marker="x", depthshade=False)
    standoff = float(plan.derived.standoff_m)
    forward, _, _ = viewing_directions(waypoints)
    picked = slice(None, None, _every(len(waypoints), MAX_TICKS))
    segments = np.stack([positions[picked], positions[picked] + 0.5 * standoff * forward[picked]], axis=1)
    ax.add_collection3d(Line3DCollection(segments, colors="k", linewidths=0.6))
    home = np.asarray(plan.home_m, dtype=float)
    ax.scatter([home[0]], [home[1]], [home[2]], marker="^", color="k", s=30, label="take-off")
    extent = np.vstack([positions, home[None, :], _structure_corners(spec)])
    span = np.maximum(np.ptp(extent, axis=0), 1e-3)
    ax.set_box_aspect(tuple(np.maximum(span, 0.15 * span.max())))
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up (m)")
    ax.legend(loc="upper left", fontsize=7)


def _structure_corners(spec: RoundSpec | BoxSpec) -> np.ndarray:
    if isinstance(spec, BoxSpec):
        return np.vstack([face_point(spec, face, np.array([0.0, face_width_m(spec, face)]),
                                     np.array([0.0, spec.height_m])) for face in FACES])
    r = max(spec.base_radius_m, float(radius_at(spec, spec.height_m)))
    return np.array([[-r, -r, 0.0], [r, r, spec.height_m]])


def _coverage_cmap(peak: int) -> tuple[ListedColormap, BoundaryNorm]:
    from matplotlib import colormaps

    levels = max(peak, 1)
    viridis = colormaps["viridis"].resampled(levels)
    colours = [(0.88, 0.88, 0.88, 1.0)] + [viridis(i) for i in range(levels)]
    return ListedColormap(colours), BoundaryNorm(np.arange(-0.5, levels + 1.0), levels + 1)


def structure_spec(plan: Plan) -> RoundSpec | BoxSpec:
    """The structure of ``plan`` as its validated spec model (``plan.structure`` is its JSON form)."""
    return TypeAdapter(StructureSpec).validate_python(plan.structure)


def coverage_grid(plan: Plan) -> tuple[np.ndarray, Unrolled]:
    """Per-sample counts (rows, columns) of stops whose image sees the point, and the unrolled grid."""
    spec = structure_spec(plan)
    shooting = [wp for wp in plan.waypoints if wp.shots > 0]
    unrolled = (_unroll_box if isinstance(spec, BoxSpec) else _unroll_round)(spec, plan, len(shooting))
    counts = visible_counts(unrolled.points, unrolled.normals, shooting, plan.camera,
                            unrolled.shape).reshape(unrolled.shape)
    return counts, unrolled


def region_coverage(plan: Plan) -> dict[str, float]:
    """Share of the region's surface seen by >= 1 and >= 2 images (``seen_1``, ``seen_2``), and ``max``."""
    counts, unrolled = coverage_grid(plan)
    seen = counts[_inside_region(unrolled)]
    if seen.size == 0:
        return {"seen_1": 0.0, "seen_2": 0.0, "max": 0.0}
    return {"seen_1": float(np.mean(seen >= 1)), "seen_2": float(np.mean(seen >= 2)), "max": float(seen.max())}


def _inside_region(unrolled: Unrolled) -> np.ndarray:
    rows, columns = unrolled.shape
    lo, hi, z0, z1 = unrolled.extent
    xs = lo + (np.arange(columns) + 0.5) * (hi - lo) / columns
    zs = z0 + (np.arange(rows) + 0.5) * (z1 - z0) / rows
    inside = np.zeros(unrolled.shape, dtype=bool)
    for a, b, c, d in unrolled.region_boxes:
        inside |= ((xs >= a) & (xs <= b))[None, :] & ((zs >= c) & (zs <= d))[:, None]
    return inside


def _draw_coverage(ax: Axes, fig: Figure, plan: Plan, spec: RoundSpec | BoxSpec) -> None:
    shooting = [wp for wp in plan.waypoints if wp.shots > 0]
    counts, unrolled = coverage_grid(plan)
    cmap, norm = _coverage_cmap(int(counts.max(initial=0)))
    image = ax.imshow(counts, origin="lower", extent=unrolled.extent, aspect="auto", cmap=cmap, norm=norm,
                      interpolation="nearest")
    peak = int(counts.max(initial=0))
    bar = fig.colorbar(image, ax=ax, fraction=0.046, pad=0.02, ticks=range(0, peak + 1, max(1, peak // 10)))
    bar.set_label("images seeing the point (one per stop; grey: none)")

    standoff = float(plan.derived.standoff_m)
    picked = shooting[::_every(len(shooting), MAX_TICKS)]
    forward, _, _ = viewing_directions(picked)
    targets = np.array([_target_of(wp, forward[i], standoff) for i, wp in enumerate(picked)]).reshape(-1, 3)
    if isinstance(spec, BoxSpec):
        boxes = _footprints_box(spec, plan, targets)
    else:
        boxes = _footprints_round(spec, plan, targets, (unrolled.extent[0], unrolled.extent[1]))
    ax.add_collection(PolyCollection(list(boxes), facecolors="none", edgecolors="white", linewidths=0.4,
                                     alpha=0.6))
    if len(boxes):
        centres = boxes.mean(axis=1)
        ax.scatter(centres[:, 0], centres[:, 1], s=3, color="red", zorder=3)
    region = [[(a, c), (b, c), (b, d), (a, d), (a, c)] for a, b, c, d in unrolled.region_boxes]
    ax.add_collection(LineCollection(region, colors="red", linestyles="dashed", linewidths=1.0))
    for position, face in unrolled.face_edges:
        ax.axvline(position, color="k", linewidth=0.5)
        ax.text(position + 0.01 * (unrolled.extent[1] - unrolled.extent[0]), unrolled.extent[3], face,
                va="top", fontsize=8, bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0})
    ax.set_xlim(unrolled.extent[0], unrolled.extent[1])
    ax.set_ylim(unrolled.extent[2], unrolled.extent[3])
    ax.set_xlabel(unrolled.xlabel)
    ax.set_ylabel("height (m)")
    ax.set_title(_coverage_summary(counts, unrolled), fontsize=9)


def _coverage_summary(counts: np.ndarray, unrolled: Unrolled) -> str:
    """Share of the region seen by at least one and at least two images (SfM needs two)."""
    seen = counts[_inside_region(unrolled)]
    if seen.size == 0:
        return "coverage"
    return (f"region seen by >= 1 image: {100 * np.mean(seen >= 1):.1f} %,  >= 2: {100 * np.mean(seen >= 2):.1f} %,"
            f"  max {int(seen.max())}")


def _title(plan: Plan) -> str:
    d = plan.derived
    batteries = d.batteries
    return (f"{plan.structure.get('type', '?')} {plan.structure.get('height_m', '?')} m  |  "
            f"standoff {d.standoff_m:.2f} m, GSD {d.gsd_mm:.2f}"
            f" mm/px  |  {d.stops} stops, {d.images} images, "
            f"{len(plan.waypoints)} waypoints, {batteries} {'battery' if batteries == 1 else 'batteries'}, "
            f"{d.flight_time_s / 60:.1f} min")


def plan_figure(plan: Plan) -> Figure:
    """The two-panel figure of ``plan`` (route in 3D, unrolled coverage)."""
    spec = structure_spec(plan)
    fig = Figure(figsize=(15, 6.5), dpi=100, layout="constrained")
    route_ax = fig.add_subplot(1, 2, 1, projection="3d")
    _draw_route_3d(route_ax, plan, spec, list(spec.keep_out))
    coverage_ax = fig.add_subplot(1, 2, 2)
    _draw_coverage(coverage_ax, fig, plan, spec)
    fig.suptitle(_title(plan), fontsize=10)
    return fig


def write_plan_png(plan: Plan, path: Path) -> Path:
    """Write ``plan.png`` (route in 3D coloured by battery, unrolled coverage map) atomically."""
    buffer = io.BytesIO()
    plan_figure(plan).savefig(buffer, format="png")
    return write_bytes_atomic(Path(path), buffer.getvalue())
