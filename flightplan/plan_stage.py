"""``towerscan plan``: spec in, plan.json + mission files + plan.png out."""

from __future__ import annotations

import logging
import re
from pathlib import Path

from core.atomic import atomic_dir
from core.errors import UserError
from flightplan.export import mission_warnings, write_missions
from flightplan.plan import Plan, write_plan
from flightplan.planner import make_plan
from flightplan.plot import write_plan_png
from flightplan.spec import DEFAULT_CAMERA, InspectionSpec, load_inspection_spec

log = logging.getLogger("towerscan.plan")

PLAN_FILE = re.compile(r"plan\.(json|png)|mission(_b\d+)?(_\d{2,})?\.(kmz|plan|csv|geojson)")
"""The names of the files ``towerscan plan`` writes: only a folder of these is replaced by a new plan."""


def _check_replaceable(out_dir: Path) -> None:
    """Refuse an output folder whose replacement would take more than an earlier plan with it."""
    target = out_dir.resolve()
    if Path.cwd().is_relative_to(target):
        raise UserError(f"{out_dir}: is the current folder or holds it; towerscan plan replaces its output "
                        "folder whole: name a folder of its own")
    if not target.exists():
        return
    if not target.is_dir():
        raise UserError(f"{out_dir}: exists and is not a folder")
    foreign = sorted(entry.name for entry in target.iterdir() if not PLAN_FILE.fullmatch(entry.name))
    if foreign:
        raise UserError(f"{out_dir}: holds files that are not a plan's ({', '.join(foreign[:3])}); towerscan plan "
                        "replaces its output folder whole: name a new folder or an earlier plan's")


def plan_inspection(spec: Path | InspectionSpec, out_dir: Path, source: str | None = None) -> tuple[Plan, list[Path]]:
    """Plan the spec's mission and write every plan file into ``out_dir``; return the plan and the paths.

    Mission files need the structure's geodetic reference; without one only ``plan.json``
    and ``plan.png`` are written (and a warning says so). ``out_dir`` is replaced whole or not at
    all (a failure, a full disk say, leaves the earlier plan as it was, and no mission of it beside
    the new one's); a folder holding other files than a plan's is a :class:`UserError`.
    """
    if isinstance(spec, InspectionSpec):
        label = source or "spec"
    else:
        label = source or str(spec)
        spec = load_inspection_spec(Path(spec))
    plan = make_plan(spec, source=label)
    if "camera" not in spec.model_fields_set:
        # The contract keeps the camera optional; but it sets the GSD, the footprint and so the image count
        # (the default 85 mm preset flew 1,875 images where a spec's own 4.5 mm camera needed 108): say so loudly.
        plan.warnings.insert(0, f"camera: not given, so planned for the preset {DEFAULT_CAMERA} "
                                f"({plan.derived.images} images at GSD {plan.derived.gsd_mm:.2f} mm): name the "
                                "camera you fly (a preset or its sensor and lens)")
    out_dir = Path(out_dir)
    _check_replaceable(out_dir)
    if plan.reference is None:
        plan.warnings.append("structure.reference is not given: no mission files (plan.json and plan.png only)")
    else:
        plan.warnings += mission_warnings(plan)
        plan.warnings.append(f"mission heights are above the take-off point home_m = "
                             f"{[round(v, 2) for v in plan.home_m[:2]]} (ENU m): take off there")
    with atomic_dir(out_dir.resolve()) as tmp:  # resolved: atomic_dir renames the folder by its name in its parent
        written = [write_plan(plan, tmp / "plan.json")]
        if plan.reference is not None:
            written += write_missions(plan, tmp)
        written.append(write_plan_png(plan, tmp / "plan.png"))
    written = [out_dir / path.relative_to(tmp) for path in written]
    for warning in plan.warnings:
        log.warning(warning)
    return plan, written


def summary_rows(plan: Plan) -> list[tuple[str, str]]:
    """The rows of the summary table ``towerscan plan`` prints."""
    d = plan.derived
    rows = [
        ("standoff", f"{d.standoff_m:.3f} m"),
        ("GSD", f"{d.gsd_mm:.4f} mm/px"),
        ("footprint", f"{d.footprint_m[0]:.3f} x {d.footprint_m[1]:.3f} m"),
        ("overlap (h / v)", f"{d.overlap['horizontal']:.0%} / {d.overlap['vertical']:.0%} planned, "
                            f"{d.overlap['horizontal_achieved']:.1%} / {d.overlap['vertical_achieved']:.1%} "
                            "flown"),
    ]
    if d.rotation_step_deg is not None:
        rows.append(("rotation step", f"{d.rotation_step_deg:.3f} deg needed, {d.column_spacing:.3f} deg flown "
                                      f"(flat approximation {d.rotation_step_flat_deg:.3f} deg)"))
    else:
        rows.append(("strip spacing", f"{d.column_spacing:.3f} m"))
    rows += [
        ("vertical step", f"{d.vertical_step_m:.4f} m"),
        ("columns x rows", f"{d.columns} x {d.rows}"),
        ("stops / images", f"{d.stops} / {d.images}"),
        ("flight time", f"{d.flight_time_s / 60:.1f} min ({d.path_length_m:.0f} m)"),
        ("batteries", str(d.batteries)),
    ]
    return rows
