"""``towerscan plan``: spec in, plan.json + mission files + plan.png out."""

from __future__ import annotations

import logging
from pathlib import Path

from flightplan.export import mission_warnings, write_missions
from flightplan.plan import Plan, write_plan
from flightplan.planner import make_plan
from flightplan.plot import write_plan_png
from flightplan.spec import InspectionSpec, load_inspection_spec

log = logging.getLogger("towerscan.plan")


def plan_inspection(spec: Path | InspectionSpec, out_dir: Path, source: str | None = None) -> tuple[Plan, list[Path]]:
    """Plan the spec's mission and write every plan file into ``out_dir``; return the plan and the paths.

    Mission files need the structure's geodetic reference; without one only ``plan.json``
    and ``plan.png`` are written (and a warning says so).
    """
    if isinstance(spec, InspectionSpec):
        label = source or "spec"
    else:
        label = source or str(spec)
        spec = load_inspection_spec(Path(spec))
    plan = make_plan(spec, source=label)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if plan.reference is None:
        plan.warnings.append("structure.reference is not given: no mission files (plan.json and plan.png only)")
    else:
        plan.warnings += mission_warnings(plan)
        plan.warnings.append(f"mission heights are above the take-off point home_m = "
                             f"{[round(v, 2) for v in plan.home_m[:2]]} (ENU m): take off there")
    written = [write_plan(plan, out_dir / "plan.json")]
    if plan.reference is not None:
        written += write_missions(plan, out_dir)
    written.append(write_plan_png(plan, out_dir / "plan.png"))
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
