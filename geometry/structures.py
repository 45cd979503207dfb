"""Surface geometry of the structures: surface coordinates to ENU points and normals.

Conventions (ARCHITECTURE.md): ENU metres, origin at the base centre on the ground;
azimuth clockwise from north, so (azimuth a, height h) on a round structure is
(r(h) sin a, r(h) cos a, h). Box faces are named in the pier's own frame before its
clockwise rotation; ``u_m`` runs from the face's left edge seen from outside.
Pure functions on numpy arrays, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec

FACES = ("north", "east", "south", "west")
"""Box faces in clockwise order seen from above."""

RoundSpec = CylinderSpec | FrustumSpec


def top_radius_m(spec: RoundSpec) -> float:
    """Radius at the top of a round structure."""
    return spec.top_radius_m if isinstance(spec, FrustumSpec) else spec.base_radius_m


def radius_at(spec: RoundSpec, height_m: np.ndarray | float) -> np.ndarray | float:
    """Section radius at ``height_m`` (linear from base to top on a frustum)."""
    fraction = np.asarray(height_m, dtype=float) / spec.height_m
    radius = spec.base_radius_m + (top_radius_m(spec) - spec.base_radius_m) * fraction
    return radius if np.ndim(height_m) else float(radius)


def cone_half_angle(spec: RoundSpec) -> float:
    """Angle of the generator from the vertical, radians (0 for a cylinder)."""
    return math.atan2(spec.base_radius_m - top_radius_m(spec), spec.height_m)


def round_point(spec: RoundSpec, azimuth_deg: np.ndarray | float, height_m: np.ndarray | float) -> np.ndarray:
    """ENU point(s) on a round surface at (azimuth, height); shape (..., 3)."""
    azimuth = np.radians(np.asarray(azimuth_deg, dtype=float))
    height = np.asarray(height_m, dtype=float)
    radius = radius_at(spec, height)
    return np.stack(np.broadcast_arrays(radius * np.sin(azimuth), radius * np.cos(azimuth), height), axis=-1)


def round_normal(spec: RoundSpec, azimuth_deg: np.ndarray | float) -> np.ndarray:
    """Outward unit normal(s) of a round surface at ``azimuth_deg`` (tilted up by the taper)."""
    azimuth = np.radians(np.asarray(azimuth_deg, dtype=float))
    beta = cone_half_angle(spec)
    return np.stack(np.broadcast_arrays(math.cos(beta) * np.sin(azimuth), math.cos(beta) * np.cos(azimuth),
                                        np.full_like(azimuth, math.sin(beta))), axis=-1)


def rotate_clockwise(xy: np.ndarray, rotation_deg: float) -> np.ndarray:
    """Rotate (x, y) vectors clockwise seen from above (north towards east) by ``rotation_deg``."""
    angle = math.radians(rotation_deg)
    cos_r, sin_r = math.cos(angle), math.sin(angle)
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([x * cos_r + y * sin_r, -x * sin_r + y * cos_r], axis=-1)


def box_frame_xy(spec: BoxSpec, points: np.ndarray) -> np.ndarray:
    """(..., 2) x, y of ENU points (..., >= 2) in the box's own frame: its clockwise rotation undone."""
    return rotate_clockwise(np.asarray(points, dtype=float)[..., :2], -spec.rotation_deg)


def box_face_index(spec: BoxSpec, points: np.ndarray) -> np.ndarray:
    """(...,) index in ``FACES`` of the face a surface point lies on: the larger of |x| and |y| in the box's
    frame relative to its half-sizes."""
    xy = box_frame_xy(spec, points)
    x, y = xy[..., 0], xy[..., 1]
    on_x = np.abs(x) / spec.width_m > np.abs(y) / spec.depth_m
    return np.where(on_x, np.where(x > 0, FACES.index("east"), FACES.index("west")),
                    np.where(y > 0, FACES.index("north"), FACES.index("south")))


def face_width_m(spec: BoxSpec, face: str) -> float:
    """Horizontal extent of a face: north/south span ``width_m``, east/west span ``depth_m``."""
    return spec.width_m if face in ("north", "south") else spec.depth_m


def _face_frame(spec: BoxSpec, face: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unrotated (left-edge point, direction of increasing u, outward normal) of a face, in xy.

    A viewer outside the north face looks south, so the face's left edge is its east end;
    likewise east face -> south end, south face -> west end, west face -> north end.
    """
    half_w, half_d = spec.width_m / 2.0, spec.depth_m / 2.0
    frames = {
        "north": ((half_w, half_d), (-1.0, 0.0), (0.0, 1.0)),
        "east": ((half_w, -half_d), (0.0, 1.0), (1.0, 0.0)),
        "south": ((-half_w, -half_d), (1.0, 0.0), (0.0, -1.0)),
        "west": ((-half_w, half_d), (0.0, -1.0), (-1.0, 0.0)),
    }
    if face not in frames:
        raise ValueError(f"unknown face {face!r} (faces: {', '.join(FACES)})")
    return tuple(np.array(v) for v in frames[face])  # type: ignore[return-value]


def face_point(spec: BoxSpec, face: str, u_m: np.ndarray | float, height_m: np.ndarray | float) -> np.ndarray:
    """ENU point(s) on a box face at (u, height); shape (..., 3)."""
    origin, along, _ = _face_frame(spec, face)
    u = np.asarray(u_m, dtype=float)[..., None]
    xy = rotate_clockwise(origin + u * along, spec.rotation_deg)
    height = np.broadcast_to(np.asarray(height_m, dtype=float), xy.shape[:-1])
    return np.concatenate([xy, height[..., None]], axis=-1)


def face_normal(spec: BoxSpec, face: str) -> np.ndarray:
    """Outward unit normal of a box face in ENU."""
    _, _, normal = _face_frame(spec, face)
    return np.append(rotate_clockwise(normal, spec.rotation_deg), 0.0)


def face_direction(spec: BoxSpec, face: str) -> np.ndarray:
    """Unit ENU vector of increasing ``u_m`` along a face."""
    _, along, _ = _face_frame(spec, face)
    return np.append(rotate_clockwise(along, spec.rotation_deg), 0.0)


def heading_towards_deg(direction_xy: np.ndarray) -> float:
    """Compass heading (clockwise from north) of a horizontal ENU direction."""
    return math.degrees(math.atan2(float(direction_xy[0]), float(direction_xy[1]))) % 360.0
