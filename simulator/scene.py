"""The scene: the inspection spec the simulator renders, checked against the structure and the plan.

Beyond the spec's own validation (unknown keys, widths <= 0, unknown faces, per-point
width lists of the wrong length), a scene's cracks must lie on its structure, in the
coordinate form the structure takes, and on one face; each problem is one
``UserError`` line naming the file, the line, the crack id and the reason.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from core.errors import UserError
from core.yamlio import load_model, read_yaml
from flightplan.plan import Plan
from flightplan.spec import CrackSpec, InspectionSpec
from geometry.chart import Chart, RoundChart, chart_for
from geometry.specs import BoxSpec
from geometry.structures import FACES, face_width_m
from simulator.cracks import Area

STRUCTURE_TOLERANCE = 1e-6
"""Numbers of the scene's and the plan's structure may differ by this (metres, degrees)."""


def _paths_problem(paths: list[tuple[list[list[float | str]], str]], chart: Chart) -> tuple[int | None, str] | None:
    """(index of the offending point of the first path or None, reason) for paths that do not fit the structure."""
    for number, (points, label) in enumerate(paths):
        faces = set()
        for index, point in enumerate(points):
            try:
                chart_id, c1, c2 = chart.parse(point)
            except ValueError as err:
                return (index if number == 0 else None), f"point {index + 1}{label}: {err}"
            problem = chart.problem(chart_id, c1, c2)
            if problem:
                return (index if number == 0 else None), f"point {index + 1}{label} {point}: {problem}"
            faces.add(chart_id)
        if len(faces) > 1:
            return None, f"points{label} lie on different faces; a crack runs on one face"
    return None


def _crack_problem(crack: CrackSpec, chart: Chart) -> tuple[int | None, str] | None:
    """(index of the offending main-path point or None, reason) for a crack that does not fit the structure."""
    return _paths_problem([(crack.points, ""), *((b.points, f" branch {n}") for n, b in
                                                  enumerate(crack.branches, start=1))], chart)


def where(path: Path, lines: dict[tuple[Any, ...], int], key: tuple[Any, ...], parent: tuple[Any, ...]) -> str:
    """``file:line`` of a key of the scene, else of its parent section, for one-line errors."""
    line = lines.get(key) or lines.get(parent)
    return f"{path}:{line}" if line else str(path)


def check_cracks(spec: InspectionSpec, chart: Chart, path: Path, lines: dict[tuple[Any, ...], int]) -> None:
    """Raise a one-line :class:`UserError` for the first crack or mark that does not fit the structure."""
    for number, crack in enumerate(spec.cracks):
        found = _crack_problem(crack, chart)
        if found is None:
            continue
        point, reason = found
        key = ("cracks", number, "points", point) if point is not None else ("cracks", number)
        raise UserError(f"{where(path, lines, key, ('cracks', number))}: cracks.{number}: crack {crack.id}: {reason}")
    for number, mark in enumerate(spec.surface.marks):
        found = _paths_problem([(mark.points, "")], chart)
        if found is not None:
            point, reason = found
            parent = ("surface", "marks", number)
            key = (*parent, "points", point) if point is not None else parent
            raise UserError(f"{where(path, lines, key, parent)}: surface.marks.{number}: {mark.kind} mark: {reason}")
    seen: set[str] = set()
    for crack in spec.cracks:
        if crack.id in seen:
            raise UserError(f"{path}: cracks: crack id {crack.id!r} appears twice")
        seen.add(crack.id)


def check_rig_target(spec: InspectionSpec, chart: Chart, path: Path, lines: dict[tuple[Any, ...], int]) -> None:
    """Raise a one-line :class:`UserError` when the rig's target is not a point of the structure."""
    if spec.rig is None:
        return
    try:
        chart_id, c1, c2 = chart.parse(spec.rig.target)
    except ValueError as err:
        problem = str(err)
    else:
        problem = chart.problem(chart_id, c1, c2)
    if problem:
        raise UserError(f"{where(path, lines, ('rig', 'target'), ('rig',))}: rig.target: {problem}")


def read_scene(path: Path) -> tuple[InspectionSpec, Chart, dict[tuple[Any, ...], int]]:
    """Read and check a scene: the spec, the chart of its structure, and each key's line (for later errors)."""
    path = Path(path)
    data, lines = read_yaml(path)
    spec = load_model(path, InspectionSpec, data, lines)
    chart = chart_for(spec.structure)
    check_cracks(spec, chart, path, lines)
    check_rig_target(spec, chart, path, lines)
    return spec, chart, lines


def load_scene(path: Path) -> tuple[InspectionSpec, Chart]:
    """Read a scene (an inspection spec YAML) and the chart of its structure; problems are ``UserError``."""
    spec, chart, _ = read_scene(path)
    return spec, chart


def _differences(scene: dict[str, Any], plan: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(scene) | set(plan)):
        if key == "keep_out":
            continue  # keep-outs shape the route, not the surface the camera sees
        a, b = scene.get(key), plan.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
            if not math.isclose(a, b, rel_tol=0.0, abs_tol=STRUCTURE_TOLERANCE):
                out.append(f"{prefix}{key} {a} in the scene, {b} in the plan")
        elif a != b and not (a in (None, 0.0) and b in (None, 0.0)):
            out.append(f"{prefix}{key} {a!r} in the scene, {b!r} in the plan")
    return out


def check_same_structure(spec: InspectionSpec, plan: Plan, scene_path: Path, plan_path: Path) -> None:
    """A scene must describe the structure the plan was made for."""
    differences = _differences(spec.structure.model_dump(), plan.structure)
    if differences:
        raise UserError(f"{scene_path}: structure differs from the plan's ({plan_path}): {differences[0]}")


def inspected_areas(spec: InspectionSpec, chart: Chart) -> list[Area]:
    """The region of the spec as native-coordinate rectangles (one per box face)."""
    heights = spec.region.height_m or (0.0, spec.structure.height_m)
    if isinstance(chart, RoundChart):
        azimuths = spec.region.azimuth_deg or (0.0, 360.0)
        return [Area(chart=0, c1=azimuths, c2=heights)]
    assert isinstance(spec.structure, BoxSpec)
    faces = spec.region.faces or list(FACES)
    return [Area(chart=FACES.index(f), c1=(0.0, face_width_m(spec.structure, f)), c2=heights) for f in faces]


def stain_area(areas: list[Area], chart: Chart) -> tuple[float, float, float, float]:
    """(u0, u1, v0, v1) in texture metres spanning the inspected areas, where stains are drawn."""
    corners = [chart.tex_of(area.chart, c1, c2) for area in areas for c1 in area.c1 for c2 in area.c2]
    us, vs = [c[0] for c in corners], [c[1] for c in corners]
    return min(us), max(us), min(vs), max(vs)
