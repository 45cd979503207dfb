"""Where the camera stops: the grid of stops over the region, in flight order.

Round structures: columns at azimuths, rows at heights; box piers: strips per face plus
oblique corner shots. Flight order follows the scheme: ``vertical`` flies each column
up then the next one down (seed 002's vertical cruise with circumferential steps);
``circumferential`` flies each row around, alternating direction. Pure geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightplan.spec import MissionSpec, RegionSpec
from geometry import imaging
from geometry.camera import Camera
from geometry.specs import BoxSpec
from geometry.structures import (
    RoundSpec,
    cone_half_angle,
    face_normal,
    face_point,
    face_width_m,
    heading_towards_deg,
    radius_at,
    round_normal,
    round_point,
)


@dataclass(frozen=True)
class Stop:
    """A camera position looking at ``target`` along the surface normal."""

    position: np.ndarray
    target: np.ndarray
    heading_deg: float
    gimbal_pitch_deg: float
    column: int
    row: int
    kind: str = "stop"


@dataclass(frozen=True)
class Grid:
    """The stops in flight order and the step figures that produced them."""

    stops: list[Stop]
    columns: int
    rows: int
    rotation_step_deg: float | None
    rotation_step_flat_deg: float | None
    column_spacing: float
    """Achieved spacing: degrees between columns (round) or metres along a face (box)."""
    row_spacing_m: float
    horizontal_overlap_achieved: float
    vertical_overlap_achieved: float
    corner_columns: int = 0


def evenly(start: float, end: float, count: int) -> np.ndarray:
    """``count`` values from start to end inclusive (the midpoint when count is 1)."""
    if count == 1:
        return np.array([(start + end) / 2.0])
    return np.linspace(start, end, count)


def _rows(region: RegionSpec, height_m: float, vertical_step: float) -> tuple[np.ndarray, float]:
    h0, h1 = region.height_m or (0.0, height_m)
    count = imaging.count_steps(h1 - h0, vertical_step)
    heights = evenly(h0, h1, count)
    spacing = (h1 - h0) / (count - 1) if count > 1 else 0.0
    return heights, spacing


def _order(columns: list[list[Stop]], scheme: str) -> list[Stop]:
    """Serpentine order: columns alternately up and down, or rows alternately around and back."""
    if scheme == "vertical":
        return [stop for index, column in enumerate(columns)
                for stop in (column if index % 2 == 0 else column[::-1])]
    rows = list(zip(*columns, strict=True))
    return [stop for index, row in enumerate(rows) for stop in (row if index % 2 == 0 else row[::-1])]


def round_grid(spec: RoundSpec, camera: Camera, mission: MissionSpec, region: RegionSpec,
               standoff_m: float) -> Grid:
    """Stops around a cylinder or frustum.

    On a frustum the circumferential step is computed on the widest section in the
    region (the smallest angle, so it holds at every height), with the radius of
    curvature seen along the normal (Meusnier) and the gimbal pitched onto the normal.
    """
    beta = cone_half_angle(spec)
    h0, h1 = region.height_m or (0.0, spec.height_m)
    widest = max(radius_at(spec, h0), radius_at(spec, h1))
    curvature_radius = imaging.circumferential_radius_of_curvature_m(widest, beta)
    step_deg = imaging.rotation_step_deg(curvature_radius, standoff_m, camera.half_fov_x_rad, mission.overlap)
    footprint_w, footprint_h = camera.footprint_m(standoff_m)
    flat_deg = imaging.flat_rotation_step_deg(footprint_w, curvature_radius, mission.overlap)
    # Along the generator the footprint is footprint_h; in height that is footprint_h cos(beta).
    vertical = imaging.vertical_step_m(footprint_h, mission.vertical_overlap) * math.cos(beta)

    a0, a1 = region.azimuth_deg or (0.0, 360.0)
    span = a1 - a0
    if span >= 360.0 - 1e-9:  # a full ring: columns close on themselves
        count = math.ceil(360.0 / step_deg - 1e-9)
        azimuths = a0 + np.arange(count) * (360.0 / count)
        spacing = 360.0 / count
    else:
        count = imaging.count_steps(span, step_deg)
        azimuths = evenly(a0, a1, count)
        spacing = span / (count - 1) if count > 1 else 0.0
    heights, row_spacing = _rows(region, spec.height_m, vertical)

    pitch = imaging.normal_gimbal_pitch_deg(beta)
    columns = []
    for column, azimuth in enumerate(azimuths):
        targets = round_point(spec, np.full_like(heights, azimuth), heights)
        positions = targets + standoff_m * round_normal(spec, azimuth)
        heading = (azimuth + 180.0) % 360.0
        columns.append([Stop(positions[row], targets[row], heading, pitch, column, row) for row in range(len(heights))])

    theta_deg = math.degrees(imaging.circle_coverage_half_angle_rad(curvature_radius, standoff_m,
                                                                     camera.half_fov_x_rad))
    return Grid(
        stops=_order(columns, mission.scheme),
        columns=len(azimuths),
        rows=len(heights),
        rotation_step_deg=step_deg,
        rotation_step_flat_deg=flat_deg,
        column_spacing=spacing,
        row_spacing_m=row_spacing,
        horizontal_overlap_achieved=1.0 - spacing / (2.0 * theta_deg) if count > 1 else 1.0,
        vertical_overlap_achieved=1.0 - row_spacing / (footprint_h * math.cos(beta)) if len(heights) > 1 else 1.0,
    )


WALK = ("north", "west", "south", "east")
"""Faces in the order ``u_m`` runs on: left to right seen from outside is anticlockwise from
above, so the right end (u = width) of each face is the left edge of the next one."""


def _walk_faces(region: RegionSpec) -> list[str]:
    """The region's faces in walking order, starting after a gap so adjacent faces stay adjacent."""
    chosen = [face for face in WALK if region.faces is None or face in region.faces]
    if len(chosen) in (1, 4):
        return chosen
    start = next(i for i, face in enumerate(WALK) if face not in chosen and WALK[(i + 1) % 4] in chosen)
    ring = WALK[start + 1:] + WALK[:start + 1]
    return [face for face in ring if face in chosen]


def box_grid(spec: BoxSpec, camera: Camera, mission: MissionSpec, region: RegionSpec, standoff_m: float) -> Grid:
    """Stops along each face (strips) and, between adjacent faces, oblique corner columns.

    The corner columns stand on an arc round the edge at the standoff, looking at the
    edge, in steps of at most ``mission.corner_step_deg`` from one face's normal to the
    next, so the edge is seen head-on and the two faces' strips are linked for SfM
    (seed 002 flies round towers only; this is our extension for piers).
    """
    footprint_w, footprint_h = camera.footprint_m(standoff_m)
    horizontal = imaging.vertical_step_m(footprint_w, mission.overlap)  # same (1 - overlap) x extent rule
    vertical = imaging.vertical_step_m(footprint_h, mission.vertical_overlap)
    heights, row_spacing = _rows(region, spec.height_m, vertical)
    faces = _walk_faces(region)

    columns: list[list[Stop]] = []
    spacings = []
    corner_columns = 0
    for position, face in enumerate(faces):
        width = face_width_m(spec, face)
        count = imaging.count_steps(width, horizontal)
        spacings.append(width / (count - 1) if count > 1 else 0.0)
        normal = face_normal(spec, face)
        heading = heading_towards_deg(-normal[:2])
        for u in evenly(0.0, width, count):
            column = len(columns)
            columns.append([Stop(face_point(spec, face, u, h) + standoff_m * normal, face_point(spec, face, u, h),
                                 heading, 0.0, column, row) for row, h in enumerate(heights)])
        following = faces[(position + 1) % len(faces)]
        is_last = position == len(faces) - 1
        adjacent = WALK[(WALK.index(face) + 1) % 4] == following
        if mission.corner_shots and adjacent and (not is_last or len(faces) == 4):
            edge = face_point(spec, face, width, 0.0)
            steps = math.ceil(90.0 / mission.corner_step_deg - 1e-9)
            for step in range(1, steps):
                # Adjacent face normals are perpendicular: cos/sin of the turn mix them into a unit vector.
                turn = math.radians(90.0 * step / steps)
                direction = math.cos(turn) * normal + math.sin(turn) * face_normal(spec, following)
                column = len(columns)
                corner_columns += 1
                columns.append([Stop(edge + np.array([0, 0, h]) + standoff_m * direction, edge + np.array([0, 0, h]),
                                     heading_towards_deg(-direction[:2]), 0.0, column, row, kind="corner")
                                for row, h in enumerate(heights)])
    spacing = max(spacings)
    return Grid(
        stops=_order(columns, mission.scheme),
        columns=len(columns),
        rows=len(heights),
        rotation_step_deg=None,
        rotation_step_flat_deg=None,
        column_spacing=spacing,
        row_spacing_m=row_spacing,
        horizontal_overlap_achieved=1.0 - spacing / footprint_w if spacing > 0 else 1.0,
        vertical_overlap_achieved=1.0 - row_spacing / footprint_h if len(heights) > 1 else 1.0,
        corner_columns=corner_columns,
    )
