"""Keeping the route clear: of the structure (minimum safe standoff) and of keep-out volumes.

An obstacle is a signed-clearance function of a point: positive outside, negative inside.
A leg whose samples come closer than allowed is repaired by pushing its midpoint out
along the obstacle's outward direction and recursing on both halves (a detour), so the
same mechanism serves the tower, the pier and the nacelle's keep-out sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geometry.specs import BoxSpec, KeepOut
from geometry.structures import RoundSpec, radius_at


@dataclass(frozen=True)
class Obstacle:
    """A volume to keep ``margin_m`` away from; ``name`` appears in error messages."""

    name: str
    margin_m: float
    structure: RoundSpec | BoxSpec | None = None
    keep_out: KeepOut | None = None

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point (N, 3) to the volume's surface, negative inside."""
        if self.keep_out is not None:
            return _keep_out_clearance(self.keep_out, points)
        assert self.structure is not None
        if isinstance(self.structure, BoxSpec):
            return _box_clearance(self.structure, points)
        return _round_clearance(self.structure, points)

    def outward(self, point: np.ndarray) -> np.ndarray:
        """Unit direction in which ``point`` moves away from the volume fastest (numeric gradient)."""
        step = 1e-4
        offsets = np.eye(3) * step
        gradient = (self.clearance(point + offsets) - self.clearance(point - offsets)) / (2 * step)
        norm = float(np.linalg.norm(gradient))
        if norm < 1e-9:  # on an axis of symmetry: any horizontal direction will do
            return np.array([1.0, 0.0, 0.0])
        return gradient / norm


def _round_clearance(spec: RoundSpec, points: np.ndarray) -> np.ndarray:
    # Horizontal distance to the surface; above the top, the distance to the top cap's rim region.
    horizontal = np.hypot(points[:, 0], points[:, 1])
    heights = np.clip(points[:, 2], 0.0, spec.height_m)
    side = horizontal - radius_at(spec, heights)
    above = points[:, 2] - spec.height_m
    return np.where(above > 0, np.maximum(side, above), side)


def _box_clearance(spec: BoxSpec, points: np.ndarray) -> np.ndarray:
    # Into the pier's own frame (undo the clockwise rotation), then the exact box distance in xy.
    angle = math.radians(spec.rotation_deg)
    x = points[:, 0] * math.cos(angle) - points[:, 1] * math.sin(angle)
    y = points[:, 0] * math.sin(angle) + points[:, 1] * math.cos(angle)
    dx = np.abs(x) - spec.width_m / 2.0
    dy = np.abs(y) - spec.depth_m / 2.0
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    inside = np.minimum(np.maximum(dx, dy), 0.0)
    side = outside + inside
    above = points[:, 2] - spec.height_m
    return np.where(above > 0, np.maximum(side, above), side)


def _keep_out_clearance(volume: KeepOut, points: np.ndarray) -> np.ndarray:
    offset = points - np.asarray(volume.centre_m)
    if volume.type == "sphere":
        return np.linalg.norm(offset, axis=1) - volume.radius_m
    assert volume.height_m is not None
    radial = np.hypot(offset[:, 0], offset[:, 1]) - volume.radius_m
    vertical = np.abs(offset[:, 2]) - volume.height_m / 2.0
    outside = np.hypot(np.maximum(radial, 0.0), np.maximum(vertical, 0.0))
    return outside + np.minimum(np.maximum(radial, vertical), 0.0)


def obstacles_for(structure: RoundSpec | BoxSpec, keep_outs: list[KeepOut], min_standoff_m: float) -> list[Obstacle]:
    """The structure (kept ``min_standoff_m`` away) and each keep-out volume (kept 0.5 m away)."""
    found = [Obstacle("the structure", min_standoff_m, structure=structure)]
    found += [Obstacle(f"keep_out[{index}]", 0.5, keep_out=volume) for index, volume in enumerate(keep_outs)]
    return found


def violated(obstacles: list[Obstacle], points: np.ndarray) -> list[Obstacle]:
    """The obstacles any of ``points`` (N, 3) comes closer to than its margin (1 mm tolerance)."""
    return [ob for ob in obstacles if np.any(ob.clearance(points) < ob.margin_m - 1e-3)]


def leg_samples(starts: np.ndarray, ends: np.ndarray, spacing_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing_m`` or closer along each leg (both ends included), and their leg index."""
    lengths = np.linalg.norm(ends - starts, axis=1)
    counts = np.maximum(2, np.ceil(lengths / spacing_m).astype(int) + 1)
    leg_index = np.repeat(np.arange(len(starts)), counts)
    first_of_leg = np.repeat(np.cumsum(counts) - counts, counts)
    fraction = (np.arange(int(counts.sum())) - first_of_leg) / np.repeat(counts - 1, counts)
    return starts[leg_index] + fraction[:, None] * (ends - starts)[leg_index], leg_index


def blocked_legs(obstacles: list[Obstacle], starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Boolean mask of the legs (N legs as start/end arrays) that come too close to an obstacle.

    One vectorised pass over all legs, so that only the few blocked ones are repaired.
    """
    points, leg_index = leg_samples(starts, ends)
    too_close = np.zeros(len(points), dtype=bool)
    for ob in obstacles:
        too_close |= ob.clearance(points) < ob.margin_m - 1e-3
    return np.bincount(leg_index, weights=too_close, minlength=len(starts)) > 0


def repair_leg(start: np.ndarray, end: np.ndarray, obstacles: list[Obstacle], depth: int = 0) -> list[np.ndarray]:
    """Intermediate points that make the leg start -> end clear of every obstacle.

    Returns the points strictly between start and end (empty when the straight leg is
    clear). Raises ``ValueError`` naming the obstacle when no detour is found.
    """
    blocking = violated(obstacles, leg_samples(start[None, :], end[None, :])[0])
    if not blocking:
        return []
    if depth >= 8:
        raise ValueError(f"no clear route between {np.round(start, 2).tolist()} and "
                         f"{np.round(end, 2).tolist()}: it enters {blocking[0].name}")
    middle = (start + end) / 2.0
    for _ in range(200):  # push out until the midpoint itself is clear, with a little to spare
        pushing = violated(obstacles, middle[None, :])
        if not pushing:
            break
        ob = pushing[0]
        shortfall = ob.margin_m - float(ob.clearance(middle[None, :])[0])
        middle = middle + ob.outward(middle) * (shortfall + 0.05)
    else:
        raise ValueError(f"no clear point near {np.round(middle, 2).tolist()}: it is inside {pushing[0].name}")
    return [*repair_leg(start, middle, obstacles, depth + 1), middle,
            *repair_leg(middle, end, obstacles, depth + 1)]
