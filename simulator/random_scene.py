"""Random scenes: a tower section or a pier the chain has never seen, drawn from a seed.

The measuring stick for every change (issue 22): structure type and size, camera and
ground sample distance, concrete, joints, formwork, stains, the distractors a real
structure shows (paint marks, rust and rain streaks, cables, a ladder, a bolt row, a
steel flange, moss, an opening, the sky past a pier's corner) and 3-8 cracks drawn
from distributions of shape and width. Nothing in the distributions is taken from the
named scenes; every draw follows from the seed alone, so a scene is reproduced by its
seed and a benchmark over fresh seeds is a benchmark over scenes nobody tuned on.

The image count is held near the demo's (about 30-60 stops) by sizing the inspected
region in image footprints: the region is 1.6-2.2 footprints wide and 1.4-1.9 high at
the drawn GSD, so a 0.3 mm scene is a small patch seen close and a 1.2 mm one a wide
stretch seen from afar, both costing the same to simulate and reconstruct.
"""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import numpy as np
import yaml
from pydantic import Field

from core.atomic import write_text_atomic
from core.models import Strict
from flightplan.spec import BranchSpec, CrackSpec, InspectionSpec, JointSpec, MarkSpec
from geometry.specs import BoxSpec
from geometry.structures import FACES, face_width_m

CRACK_KINDS = ("straight", "wavy", "branched", "along_joint", "crossing_joint", "corner")
"""Shapes of crack a scene draws from; ``along_joint`` needs a joint, ``corner`` a pier."""
SENSOR_MM, SENSOR_PX = (6.17, 4.63), (2000, 1500)
"""The inspection camera's 1/2.3" sensor and pixel grid; the focal length is drawn to give the GSD."""
MIN_CRACK_GAP_M = 0.04
"""Two cracks of one scene keep at least this apart, so the evaluation can tell them apart."""
EDGE_MARGIN = 0.08
"""Cracks keep this fraction of the region's width and height from its edges (the coverage thins there)."""


class RandomSceneOptions(Strict):
    """What a random scene may hold."""

    scale: Annotated[float, Field(gt=0, le=1)] = 0.5
    """Pixel scale the scene is simulated at; the GSD range holds at this scale."""
    gsd_mm: tuple[float, float] = (0.3, 1.2)
    cracks: tuple[int, int] = (3, 8)
    width_mm: tuple[float, float] = (0.1, 3.0)
    """Range of a crack's widest point (log-uniform); it tapers to a fifth of that at its tips."""
    distractors: bool = True
    pier_share: Annotated[float, Field(ge=0, le=1)] = 0.5


@dataclass
class RandomScene:
    """A drawn scene, its seed and what each crack and mark was drawn as."""

    seed: int
    spec: InspectionSpec
    crack_kinds: dict[str, str] = field(default_factory=dict)

    def yaml_text(self) -> str:
        """The scene as an inspection spec YAML, with its seed and the crack kinds in the header."""
        kinds = ", ".join(f"{crack_id} {kind}" for crack_id, kind in self.crack_kinds.items())
        body = yaml.safe_dump(self.spec.model_dump(mode="json", exclude_defaults=True), sort_keys=False,
                              default_flow_style=None, width=120)
        return f"# Random scene, seed {self.seed} (towerscan simulator.random_scene).\n# Cracks: {kinds}\n{body}"


def new_seed() -> int:
    """A fresh seed for a scene nobody has seen (print it: it reproduces the scene)."""
    return secrets.randbits(31)


@dataclass
class _Frame:
    """The inspected region in metric surface coordinates: x across (m), h up (m), and how to write points."""

    width_m: float
    heights: tuple[float, float]
    face: str | None
    azimuth0_deg: float
    radius_m: float
    joints: list[JointSpec]

    def point(self, x_m: float, h_m: float) -> list[float | str]:
        if self.face is not None:
            return [self.face, round(x_m, 4), round(h_m, 5)]
        return [round((self.azimuth0_deg + math.degrees(x_m / self.radius_m)) % 360.0, 5), round(h_m, 5)]

    def inside(self, x_m: float, h_m: float) -> bool:
        margin_x, margin_h = EDGE_MARGIN * self.width_m, EDGE_MARGIN * (self.heights[1] - self.heights[0])
        return (margin_x <= x_m <= self.width_m - margin_x
                and self.heights[0] + margin_h <= h_m <= self.heights[1] - margin_h)


def _structure(rng: np.random.Generator, options: RandomSceneOptions, footprint: tuple[float, float]
               ) -> tuple[dict, dict, list[_Frame]]:
    """Structure, region and the frames of its faces: a tower section (cylinder) or a pier (box)."""
    region_w = footprint[0] * rng.uniform(1.6, 2.2)
    region_h = footprint[1] * rng.uniform(1.4, 1.9)
    h0 = float(rng.uniform(0.6, 3.0))
    heights = (round(h0, 3), round(h0 + region_h, 3))
    reference = {"lat": round(float(rng.uniform(-60, 65)), 4), "lon": round(float(rng.uniform(-180, 180)), 4),
                 "alt_m": round(float(rng.uniform(0, 900)), 1)}
    height_m = round(heights[1] + rng.uniform(0.5, 3.0), 3)
    if rng.random() >= options.pier_share:
        radius = float(rng.uniform(1.5, 3.5))
        span_deg = math.degrees(region_w / radius)
        azimuth0 = float(rng.uniform(0, 360 - span_deg))
        structure = {"type": "cylinder", "base_radius_m": round(radius, 3), "height_m": height_m,
                     "reference": reference}
        region = {"azimuth_deg": [round(azimuth0, 4), round(azimuth0 + span_deg, 4)], "height_m": list(heights)}
        return structure, region, [_Frame(region_w, heights, None, azimuth0, radius, [])]
    # A pier: one face, or two that meet at a corner (then the camera sees past the corner, at the sky).
    two = rng.random() < 0.5
    first = int(rng.integers(4))
    faces = [FACES[first], FACES[(first + 1) % 4]] if two else [FACES[first]]
    spans = [region_w * float(rng.uniform(0.55, 0.75)) for _ in faces] if two else [region_w]
    other = region_w * float(rng.uniform(0.5, 1.2))
    # North and south faces span the width, east and west the depth (geometry.structures.face_width_m).
    along = {FACES.index(f) % 2: max(0.4, span) for f, span in zip(faces, spans, strict=True)}
    structure = {"type": "box", "width_m": round(along.get(0, other), 3), "depth_m": round(along.get(1, other), 3),
                 "height_m": height_m, "rotation_deg": round(float(rng.uniform(0, 90)), 2), "reference": reference}
    box = BoxSpec.model_validate(structure)
    frames = [_Frame(face_width_m(box, f), heights, f, 0.0, 0.0, []) for f in faces]
    return structure, {"faces": faces, "height_m": list(heights)}, frames


def _joints(rng: np.random.Generator, heights: tuple[float, float]) -> list[JointSpec]:
    """None, one or two horizontal joints (segment or lift joints, 3-10 mm) inside the region."""
    count = int(rng.choice([0, 1, 1, 2]))
    span = heights[1] - heights[0]
    levels = sorted(rng.uniform(heights[0] + 0.2 * span, heights[1] - 0.2 * span, count))
    if count == 2 and levels[1] - levels[0] < 0.25 * span:
        levels = levels[:1]
    return [JointSpec(height_m=round(float(h), 4), width_mm=round(float(rng.uniform(3, 10)), 2)) for h in levels]


def _widths(rng: np.random.Generator, options: RandomSceneOptions, n: int, peak_mm: float | None = None
            ) -> list[float]:
    """Widths at ``n`` points: a log-uniform peak, tapering to a fifth of it at the tips, jittered."""
    low, high = options.width_mm
    peak = peak_mm if peak_mm is not None else math.exp(rng.uniform(math.log(low), math.log(high)))
    taper = 0.2 + 0.8 * np.sin(np.linspace(0.0, 1.0, n) * math.pi)
    jitter = np.exp(rng.normal(0.0, 0.15, n))
    return [round(float(max(0.05, peak * t * j)), 4) for t, j in zip(taper, jitter, strict=True)]


def _walk(rng: np.random.Generator, start: tuple[float, float], angle: float, length_m: float, n: int,
          bend_deg: float) -> list[tuple[float, float]]:
    """A polyline of ``n`` points from ``start`` heading ``angle`` (radians from +x), bending ``bend_deg`` a step."""
    points = [start]
    step = length_m / (n - 1)
    for _ in range(n - 1):
        angle += rng.normal(0.0, math.radians(bend_deg))
        x, h = points[-1]
        points.append((x + step * math.cos(angle), h + step * math.sin(angle)))
    return points


def _crack_path(rng: np.random.Generator, kind: str, frame: _Frame) -> tuple[list[tuple[float, float]], float]:
    """Points (x, h) of one crack of ``kind`` and its bend per step; may leave the frame (the caller retries)."""
    span_h = frame.heights[1] - frame.heights[0]
    size = min(frame.width_m, span_h)
    length = float(rng.uniform(0.3, 0.75)) * size
    if kind in ("along_joint", "crossing_joint") and frame.joints:
        joint = frame.joints[int(rng.integers(len(frame.joints)))]
        if kind == "along_joint":
            # A bending crack beside a segment joint: 2-30 mm from its edge, above or below, nearly level.
            side, gap_mm = float(rng.choice([-1.0, 1.0])), float(rng.uniform(2.0, 30.0))
            x0 = float(rng.uniform(0.1, 0.5)) * frame.width_m
            gaps = np.clip(gap_mm + rng.normal(0.0, 1.0, 4), 2.0, 30.0)
            points = [(x0 + length * k / 3.0, joint.height_m + side * (joint.width_mm / 2.0 + g) / 1000.0)
                      for k, g in enumerate(gaps)]
            return points, 0.0
        angle = math.pi / 2.0 + rng.normal(0.0, math.radians(20.0))
        start = (float(rng.uniform(0.2, 0.8)) * frame.width_m - 0.5 * length * math.cos(angle),
                 joint.height_m - float(rng.uniform(0.3, 0.7)) * length * math.sin(angle))
        return _walk(rng, start, angle, length, 5, 10.0), 10.0
    if kind == "corner":
        # Near the arris: 20-100 mm in from the face's left or right edge, running up.
        inset = float(rng.uniform(0.02, 0.1))
        x0 = inset if rng.random() < 0.5 else frame.width_m - inset
        start = (x0, frame.heights[0] + float(rng.uniform(0.1, 0.3)) * span_h)
        return _walk(rng, start, math.pi / 2.0 + rng.normal(0.0, math.radians(5.0)), length, 4, 3.0), 3.0
    # Straight, wavy or branched: vertical, horizontal or diagonal in equal shares.
    angle = [math.pi / 2.0, 0.0, rng.choice([-1.0, 1.0]) * rng.uniform(math.pi / 6.0, math.pi / 3.0)][
        int(rng.integers(3))] + rng.normal(0.0, math.radians(8.0))
    start = (float(rng.uniform(0.1, 0.9)) * frame.width_m, frame.heights[0] + float(rng.uniform(0.1, 0.9)) * span_h)
    bend = 2.0 if kind == "straight" else 15.0
    return _walk(rng, start, angle, length, 3 if kind == "straight" else int(rng.integers(4, 7)), bend), bend


def _apart(points: list[tuple[float, float]], frame_index: int, taken: list[tuple[int, np.ndarray]]) -> bool:
    """Whether ``points`` keep ``MIN_CRACK_GAP_M`` from every crack already drawn on the same face."""
    line = _dense(points)
    for index, other in taken:
        if index == frame_index and np.min(np.linalg.norm(line[:, None] - other[None], axis=-1)) < MIN_CRACK_GAP_M:
            return False
    return True


def _dense(points: list[tuple[float, float]], step_m: float = 0.01) -> np.ndarray:
    out = []
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(2, math.ceil(math.dist(a, b) / step_m))
        out.append(np.linspace(a, b, n))
    return np.concatenate(out)


def _cracks(rng: np.random.Generator, options: RandomSceneOptions, frames: list[_Frame]
            ) -> tuple[list[CrackSpec], dict[str, str]]:
    """3-8 cracks of drawn kinds that lie in the region and keep apart; the kind of each."""
    count = int(rng.integers(options.cracks[0], options.cracks[1] + 1))
    specs, kinds, taken = [], {}, []
    for _ in range(count * 30):
        if len(specs) == count:
            break
        frame_index = int(rng.integers(len(frames)))
        frame = frames[frame_index]
        allowed = [k for k in CRACK_KINDS if (k not in ("along_joint", "crossing_joint") or frame.joints)
                   and (k != "corner" or frame.face is not None)]
        kind = allowed[int(rng.integers(len(allowed)))]
        points, bend = _crack_path(rng, kind, frame)
        if not all(frame.inside(*p) for p in points) or not _apart(points, frame_index, taken):
            continue
        branches = []
        if kind == "branched":
            at = int(rng.integers(1, len(points) - 1))
            heading = math.atan2(points[at + 1][1] - points[at][1], points[at + 1][0] - points[at][0])
            arm = _walk(rng, points[at], heading + rng.choice([-1.0, 1.0]) * rng.uniform(math.pi / 6, math.pi / 3),
                        math.dist(points[0], points[-1]) * float(rng.uniform(0.25, 0.5)), 3, 10.0)
            if not all(frame.inside(*p) for p in arm):
                continue
        widths = _widths(rng, options, len(points))
        if kind == "branched":
            # The branch leaves at most as wide as the main crack there and tapers to its tip.
            start = widths[at] * float(rng.uniform(0.4, 0.8))
            branches = [BranchSpec(points=[frame.point(*p) for p in arm],
                                   width_mm=[round(start, 4), round(start * 0.6, 4), round(max(0.05, start * 0.2), 4)])]
        crack_id = f"X{len(specs) + 1}"
        specs.append(CrackSpec(id=crack_id, points=[frame.point(*p) for p in points], width_mm=widths,
                               tortuosity_mm=round(float(rng.uniform(0.5, 2.5)), 3) if bend >= 10.0 else None,
                               branches=branches))
        kinds[crack_id] = kind
        taken.append((frame_index, _dense(points)))
    return specs, kinds


def _mark(kind: str, frame: _Frame, points: list[tuple[float, float]], width_mm: float | list[float],
          factor: float) -> MarkSpec:
    widths = [round(float(w), 2) for w in width_mm] if isinstance(width_mm, list) else round(float(width_mm), 2)
    return MarkSpec(kind=kind, points=[frame.point(*p) for p in points], width_mm=widths,
                    albedo_factor=round(float(factor), 3))


def _distractors(rng: np.random.Generator, frames: list[_Frame]) -> list[MarkSpec]:
    """Three to six of the things on a real structure that look like cracks to a detector, or hide them."""
    marks: list[MarkSpec] = []
    draws = rng.choice(["paint", "rust", "rain", "cable", "ladder", "bolt", "flange", "moss", "opening"],
                       size=int(rng.integers(3, 7)), replace=False)
    for kind in draws:
        frame = frames[int(rng.integers(len(frames)))]
        h0, h1 = frame.heights
        span_h, width = h1 - h0, frame.width_m
        x, h = float(rng.uniform(0.1, 0.9)) * width, h0 + float(rng.uniform(0.1, 0.9)) * span_h
        if kind == "paint":  # a sprayed inspector's stroke or number: a few straight strokes
            for _ in range(int(rng.integers(1, 4))):
                angle = rng.uniform(0, math.pi)
                length = float(rng.uniform(0.05, 0.2))
                end = (x + length * math.cos(angle), h + length * math.sin(angle))
                marks.append(_mark(kind, frame, [(x, h), end], float(rng.uniform(4, 15)),
                                   float(rng.choice([rng.uniform(0.2, 0.4), rng.uniform(1.4, 1.7)]))))
                x, h = end
        elif kind in ("rust", "rain"):  # run-off from a bolt or a ledge: long, narrow, straight down
            length = float(rng.uniform(0.2, 0.8)) * span_h
            wide = (5, 25) if kind == "rust" else (2, 8)
            top = float(rng.uniform(*wide))
            marks.append(_mark(kind, frame, [(x, h1), (x + rng.normal(0, 0.01), h1 - length)], [top, top * 0.4],
                               float(rng.uniform(0.55, 0.8) if kind == "rust" else rng.uniform(0.75, 0.9))))
        elif kind == "cable":  # a lightning conductor or a conduit run up the surface
            marks.append(_mark(kind, frame, [(x, h0), (x + rng.normal(0, 0.02), h1)], float(rng.uniform(8, 25)),
                               float(rng.uniform(0.25, 0.5))))
        elif kind == "ladder":  # two rails and rungs every 0.28 m
            gap = float(rng.uniform(0.35, 0.45))
            for rail in (x, x + gap):
                marks.append(_mark(kind, frame, [(rail, h0), (rail, h1)], 30.0, 0.35))
            for rung in np.arange(h0 + 0.1, h1, 0.28):
                marks.append(_mark(kind, frame, [(x, float(rung)), (x + gap, float(rung))], 25.0, 0.4))
        elif kind == "bolt":  # a row of bolt heads on a flange or bracket
            spacing, size = float(rng.uniform(0.08, 0.2)), float(rng.uniform(18, 36))
            for bolt_x in np.arange(0.05 * width, 0.95 * width, spacing):
                marks.append(_mark(kind, frame, [(float(bolt_x), h), (float(bolt_x) + size / 2000.0, h)], size, 0.3))
        elif kind == "flange":  # a galvanised steel band round the section
            marks.append(_mark(kind, frame, [(0.0, h), (width, h)], float(rng.uniform(60, 150)),
                               float(rng.uniform(1.3, 1.6))))
        elif kind == "moss":  # a dark, blotchy patch low on the surface
            for _ in range(int(rng.integers(3, 7))):
                cx, cy = x + rng.normal(0, 0.05), h0 + float(rng.uniform(0.05, 0.3)) * span_h
                size = float(rng.uniform(30, 90))
                marks.append(_mark(kind, frame, [(cx, cy), (cx + size / 2000.0, cy + size / 3000.0)], size,
                                   float(rng.uniform(0.5, 0.75))))
        else:  # an opening: a dark door or hatch recess with a bright frame
            w, tall = min(0.25 * width, float(rng.uniform(0.2, 0.6))), min(0.5 * span_h, float(rng.uniform(0.3, 1.0)))
            marks.append(_mark(kind, frame, [(x, h - tall / 2), (x, h + tall / 2)], w * 1000.0, 0.12))
            for side in (x - w / 2, x + w / 2):
                marks.append(_mark(kind, frame, [(side, h - tall / 2), (side, h + tall / 2)], 20.0, 1.4))
    return [m for m in marks if _on_faces(m, frames)]


def _on_faces(mark: MarkSpec, frames: list[_Frame]) -> bool:
    """Whether every point of a mark lies within the heights and across-widths of the region."""
    frame = frames[0] if mark.points[0][0] not in FACES else next(f for f in frames if f.face == mark.points[0][0])
    for point in mark.points:
        h = float(point[-1])
        if not frame.heights[0] - 0.5 <= h <= frame.heights[1] + 0.5:
            return False
        if frame.face is not None and not 0.0 <= float(point[1]) <= frame.width_m:
            return False
    return True


def random_scene(seed: int, options: RandomSceneOptions | None = None) -> RandomScene:
    """The scene of ``seed``: a tower section or a pier with joints, distractors and 3-8 cracks."""
    options = options or RandomSceneOptions()
    rng = np.random.default_rng([seed, 0x5CE4E])
    gsd_mm = math.exp(rng.uniform(*np.log(options.gsd_mm)))
    standoff_m = float(rng.uniform(0.7, 1.6))
    pitch_mm = SENSOR_MM[0] / (SENSOR_PX[0] * options.scale)  # the pixel pitch at the simulated scale
    focal_mm = standoff_m * 1000.0 * pitch_mm / gsd_mm
    footprint = (SENSOR_PX[0] * options.scale * gsd_mm / 1000.0, SENSOR_PX[1] * options.scale * gsd_mm / 1000.0)
    structure, region, frames = _structure(rng, options, footprint)
    joints = _joints(rng, tuple(region["height_m"]))
    for frame in frames:
        frame.joints = joints
    cracks, kinds = _cracks(rng, options, frames)
    surface = {"seed": int(rng.integers(1 << 30)), "albedo": round(float(rng.uniform(0.4, 0.7)), 3),
               "joints": joints, "stains": int(rng.integers(0, 7)),
               "formwork_m": None if rng.random() < 0.2 else (round(float(rng.uniform(0.8, 1.5)), 3),
                                                             round(float(rng.uniform(1.5, 3.0)), 3)),
               "sun_azimuth_deg": round(float(rng.uniform(0, 360)), 1),
               "sun_elevation_deg": round(float(rng.uniform(10, 60)), 1),
               "marks": _distractors(rng, frames) if options.distractors else []}
    spec = InspectionSpec.model_validate({
        "structure": structure, "region": region, "surface": surface, "cracks": cracks,
        "camera": {"sensor_width_mm": SENSOR_MM[0], "sensor_height_mm": SENSOR_MM[1], "width_px": SENSOR_PX[0],
                   "height_px": SENSOR_PX[1], "focal_mm": round(focal_mm, 4)},
        "mission": {"standoff_m": round(standoff_m, 4), "overlap": 0.6, "vertical_overlap": 0.6,
                    "scheme": "vertical", "burst": 1},
        "simulation": {"seed": int(rng.integers(1 << 30)), "noise_sigma": round(float(rng.uniform(0.005, 0.02)), 4),
                       "exposure_sigma": round(float(rng.uniform(0.03, 0.12)), 3)}})
    return RandomScene(seed=seed, spec=spec, crack_kinds=kinds)


def write_random_scene(path: Path, seed: int, options: RandomSceneOptions | None = None) -> RandomScene:
    """Draw the scene of ``seed`` and write it as an inspection spec YAML to ``path`` (atomically)."""
    scene = random_scene(seed, options)
    write_text_atomic(Path(path), scene.yaml_text())
    return scene
