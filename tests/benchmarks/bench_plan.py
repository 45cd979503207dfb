"""Benchmark: planning time of a 130 m tower at seed 002's 2 m standoff (goal: under a second), and the time
of each plan's ``plan.png`` (goal: under 2 s for 1000 waypoints, formerly a timed unit test).

usage: python tests/benchmarks/bench_plan.py [OUT.json]
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from flightplan.planner import make_plan
from flightplan.plot import write_plan_png
from flightplan.spec import InspectionSpec
from tests.test_export import REFERENCE, ring_plan

CASES = {
    "cylinder 130 m, seed 002 camera, 2 m, 50 %": {
        "structure": {"type": "cylinder", "base_radius_m": 1.75, "height_m": 130.0},
        "camera": "seed002_apsc_85mm",
        "mission": {"standoff_m": 2.0, "overlap": 0.5, "vertical_overlap": 0.5, "battery_min": 40,
                    "allow_above_ceiling": True},
    },
    "frustum 100 m, Mavic 3, 0.3 mm crack at 2 px": {
        "structure": {"type": "frustum", "base_radius_m": 4.0, "top_radius_m": 2.0, "height_m": 100.0,
                      "keep_out": [{"type": "sphere", "centre_m": [0, 0, 103], "radius_m": 5}]},
        "camera": "dji_mavic3",
        "mission": {"min_crack_width_mm": 0.3, "pixels_across_crack": 2, "battery_min": 30},
    },
    "box pier 4 x 3 x 25 m, Mavic 3, 1.5 m": {
        "structure": {"type": "box", "width_m": 4.0, "depth_m": 3.0, "height_m": 25.0, "rotation_deg": 20},
        "camera": "dji_mavic3",
        "mission": {"standoff_m": 1.5, "battery_min": 30},
    },
}


def best_s(step: object, repeats: int = 3) -> float:
    """The best of ``repeats`` wall times of ``step()`` (the machine is shared)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path("bench_plan.json")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        write_plan_png(ring_plan(reference=REFERENCE), Path(tmp) / "warm.png")  # imports and fonts out of the timing
        ring = ring_plan(columns=40, rows=25, burst=3, reference=REFERENCE, radius=4.0, batteries=3, transit_every=0)
        rows.append({"case": f"ring of {len(ring.waypoints)} waypoints (plan.png only)", "best_s": None,
                     "png_s": best_s(lambda: write_plan_png(ring, Path(tmp) / "ring.png"), 2),
                     "stops": ring.derived.stops, "images": ring.derived.images, "columns": 40, "rows": 25,
                     "batteries": ring.derived.batteries, "flight_time_h": ring.derived.flight_time_s / 3600})
        for name, sections in CASES.items():
            spec = InspectionSpec.model_validate(sections)
            plan = make_plan(spec)
            d = plan.derived
            rows.append({"case": name, "best_s": best_s(lambda spec=spec: make_plan(spec)),
                         "png_s": best_s(lambda plan=plan: write_plan_png(plan, Path(tmp) / "plan.png"), 1),
                         "stops": d.stops, "images": d.images, "columns": d.columns, "rows": d.rows,
                         "batteries": d.batteries, "flight_time_h": d.flight_time_s / 3600})
    print(f"{'case':48} {'plan s':>7} {'png s':>7} {'stops':>7} {'images':>7} {'cols x rows':>12} {'batt':>5} "
          f"{'flight h':>8}")
    for r in rows:
        plan_s = "-" if r["best_s"] is None else f"{r['best_s']:.3f}"
        print(f"{r['case']:48} {plan_s:>7} {r['png_s']:7.3f} {r['stops']:7d} {r['images']:7d} "
              f"{str(r['columns']) + ' x ' + str(r['rows']):>12} {r['batteries']:5d} {r['flight_time_h']:8.1f}")
    out.write_text(json.dumps({"benchmark": "plan", "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
