"""Crack paths in surface coordinates: from the scene, with optional meander and branches; at random.

A scene crack runs linearly in its surface coordinates between its points (a helix
segment on a cylinder; CONTRACTS.md), with the width linear in between. Each path is
sampled densely (``STEP_M``) so that the very same polyline is rendered and written
as truth: the meander (``tortuosity_mm``) and branches then belong to both.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from flightplan.spec import BranchSpec, CrackSpec, MarkSpec
from geometry.chart import Chart
from geometry.polylines import arc_length
from geometry.structures import FACES

STEP_M = 0.001
"""Spacing of path vertices on the surface: a helix sampled at 1 mm on a 1.75 m radius deviates
from its chords by 7e-8 m."""
MEANDER_WAVELENGTHS_M = (0.08, 0.035, 0.015, 0.006)
"""Wavelengths of the meander's sine components; amplitudes fall as wavelength^0.7 (rougher at
small scale, as crack profiles are self-affine)."""


@dataclass
class CrackPath:
    """One polyline on one chart: native coordinates (c1 unwrapped) and width per vertex."""

    chart: int
    c1: np.ndarray
    c2: np.ndarray
    widths_m: np.ndarray


@dataclass
class Crack:
    """A crack: its main path and its branches."""

    id: str
    main: CrackPath
    branches: list[CrackPath] = field(default_factory=list)

    @property
    def paths(self) -> list[CrackPath]:
        """Main path first, then the branches."""
        return [self.main, *self.branches]


def _metric(chart: Chart, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Approximate metric coordinates (n, 2) along a path: native steps times the local scale."""
    scale = chart.scale_at(c2)
    steps = np.diff(np.stack([c1, c2], axis=-1), axis=0) * (scale[1:] + scale[:-1]) / 2.0
    return np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])


def _densify(chart: Chart, c1: np.ndarray, c2: np.ndarray, widths: np.ndarray) -> tuple[np.ndarray, ...]:
    """Vertices every ``STEP_M`` or closer, linear in native coordinates within each segment."""
    metric = _metric(chart, c1, c2)
    pieces = []
    for i in range(len(c1) - 1):
        n = max(1, math.ceil(float(np.linalg.norm(metric[i + 1] - metric[i])) / STEP_M))
        f = np.arange(n) / n
        pieces.append(np.stack([c1[i] + f * (c1[i + 1] - c1[i]), c2[i] + f * (c2[i + 1] - c2[i]),
                                widths[i] + f * (widths[i + 1] - widths[i])], axis=-1))
    pieces.append(np.array([[c1[-1], c2[-1], widths[-1]]]))
    dense = np.concatenate(pieces)
    return dense[:, 0], dense[:, 1], dense[:, 2]


def _meander(chart: Chart, c1: np.ndarray, c2: np.ndarray, amplitude_m: float,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Displace a dense path across itself by a sum of random-phase sines of RMS ``amplitude_m``.

    The displacement tapers to zero over the first and last 2 cm, so the tips stay put.
    """
    metric = _metric(chart, c1, c2)
    s = arc_length(metric)
    weights = np.array(MEANDER_WAVELENGTHS_M) ** 0.7
    weights *= math.sqrt(2.0) / np.linalg.norm(weights)  # a sine's RMS is 1/sqrt(2)
    phases = rng.uniform(0.0, 2.0 * math.pi, len(weights))
    offset = sum(w * np.sin(2.0 * math.pi * s / lam + p) for w, lam, p in zip(weights, MEANDER_WAVELENGTHS_M, phases,
                                                                                strict=True))
    offset = amplitude_m * offset * np.clip(np.minimum(s, s[-1] - s) / 0.02, 0.0, 1.0)
    tangent = np.gradient(metric, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    scale = chart.scale_at(c2)
    return c1 + offset * normal[:, 0] / scale[:, 0], c2 + offset * normal[:, 1] / scale[:, 1]


def _path(owner: str, chart: Chart, points: list[list[float | str]], width_mm: float | list[float],
          tortuosity_mm: float | None, rng: np.random.Generator | None) -> CrackPath:
    parsed = [chart.parse(point) for point in points]
    charts = {p[0] for p in parsed}
    if len(charts) > 1:
        raise ValueError(f"{owner}: its points lie on different faces; a crack runs on one face")
    c1 = np.array([p[1] for p in parsed])
    c2 = np.array([p[2] for p in parsed])
    if chart.c1_period is not None:
        c1 = np.unwrap(c1, period=chart.c1_period)
    widths = np.broadcast_to(np.asarray(width_mm, dtype=float) / 1000.0, c1.shape)
    c1, c2, widths = _densify(chart, c1, c2, widths)
    if tortuosity_mm and rng is not None:
        c1, c2 = _meander(chart, c1, c2, tortuosity_mm / 1000.0, rng)
    return CrackPath(chart=parsed[0][0], c1=c1, c2=c2, widths_m=widths)


def build_crack(spec: CrackSpec, chart: Chart, seed: int) -> Crack:
    """The rendered and true geometry of a scene crack; the meander is seeded by ``seed`` and the id.

    A point in the wrong form for the structure, or points on different faces, is a ``ValueError``.
    """
    rng = np.random.default_rng([seed, zlib.crc32(spec.id.encode())])
    owner = f"crack {spec.id}"
    main = _path(owner, chart, spec.points, spec.width_mm, spec.tortuosity_mm, rng)
    branches = [_path(f"{owner} branch {n}", chart, b.points, b.width_mm, spec.tortuosity_mm, rng)
                for n, b in enumerate(spec.branches, start=1)]
    return Crack(id=spec.id, main=main, branches=branches)


def build_mark(spec: MarkSpec, chart: Chart) -> CrackPath:
    """The band a distractor mark paints: the scene's points run linearly in surface coordinates, as a crack's."""
    return _path(f"{spec.kind} mark", chart, spec.points, spec.width_mm, None, None)


@dataclass(frozen=True)
class Area:
    """A rectangle of native coordinates on one chart where random cracks may start."""

    chart: int
    c1: tuple[float, float]
    c2: tuple[float, float]


def _native_point(chart: Chart, chart_id: int, c1: float, c2: float) -> list[float | str]:
    """A scene point for native coordinates (the inverse of ``chart.parse``)."""
    if chart.c1_period is not None:
        return [round(c1 % 360.0, 5), round(c2, 5)]
    return [FACES[chart_id], round(c1, 5), round(c2, 5)]


def _walk(chart: Chart, area: Area, start: tuple[float, float], angle: float, length_m: float, n: int,
          rng: np.random.Generator) -> list[tuple[float, float]]:
    """A polyline of ``n`` points from ``start``, bending by about 15 degrees a step, kept in ``area``."""
    points = [start]
    step = length_m / (n - 1)
    for _ in range(n - 1):
        angle += rng.normal(0.0, math.radians(15.0))
        c1, c2 = points[-1]
        scale = chart.scale_at(np.array([c2]))[0]
        c1 = c1 + step * math.sin(angle) / scale[0]
        c2 = float(np.clip(c2 + step * math.cos(angle) / scale[1], *area.c2))
        if chart.c1_period is None:
            c1 = float(np.clip(c1, *area.c1))
        points.append((c1, c2))
    return points


def random_crack_specs(chart: Chart, areas: list[Area], count: int, seed: int) -> list[CrackSpec]:
    """``count`` plausible cracks (ids R1, R2, ...) in ``areas``, reproducible from ``seed``.

    Orientation vertical, horizontal or diagonal in equal shares, 0.1-0.6 m long, a width
    of 0.1-2 mm (log-uniform, varying along the crack and thinning to the tips), a meander
    on two in three, a branch on one in four: the variety a training set needs.
    """
    rng = np.random.default_rng([seed, 0x5EED])
    specs = []
    for number in range(1, count + 1):
        area = areas[int(rng.integers(len(areas)))]
        start = (float(rng.uniform(*area.c1)), float(rng.uniform(*area.c2)))
        kind = int(rng.integers(3))
        angle = [0.0, math.pi / 2.0, rng.choice([-1.0, 1.0]) * rng.uniform(math.pi / 6.0, math.pi / 3.0)][kind]
        angle += rng.normal(0.0, math.radians(8.0)) + (math.pi if rng.random() < 0.5 else 0.0)
        n = int(rng.integers(3, 7))
        points = _walk(chart, area, start, angle, float(rng.uniform(0.1, 0.6)), n, rng)
        base = math.exp(rng.uniform(math.log(0.1), math.log(2.0)))
        taper = np.sin(np.linspace(0.25, 0.75, n) * math.pi)
        widths = [round(float(base * t * math.exp(rng.normal(0.0, 0.25))), 4) for t in taper]
        branches = []
        if rng.random() < 0.25:
            at = int(rng.integers(1, n - 1))
            turn = rng.choice([-1.0, 1.0]) * rng.uniform(math.pi / 6.0, math.pi / 3.0)
            arm = _walk(chart, area, points[at], angle + turn, float(rng.uniform(0.05, 0.25)), 3, rng)
            branches.append(BranchSpec(points=[_native_point(chart, area.chart, *p) for p in arm],
                                       width_mm=[widths[at] * 0.6, widths[at] * 0.4, max(widths[at] * 0.2, 0.05)]))
        specs.append(CrackSpec(id=f"R{number}", points=[_native_point(chart, area.chart, *p) for p in points],
                               width_mm=widths, tortuosity_mm=round(float(rng.uniform(0.3, 2.0)), 3)
                               if rng.random() < 2.0 / 3.0 else None, branches=branches))
    return specs
