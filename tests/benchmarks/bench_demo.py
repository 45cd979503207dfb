"""Benchmark: ``towerscan demo`` wall time per stage and its accuracy (issue 9: goal under 10 minutes on 2 cores).

usage: python tests/benchmarks/bench_demo.py [OUT.json] [-w WORK] [--scene SCENE] [--scale 0.5] [--max-images N]

``--scene``: another simulator scene, e.g. ``tests/benchmarks/scenes/wide_cracks.yaml`` (cracks 2-4 GSD
wide, where the packaged scene has none, so the width error can be measured) or the pier.

Runs :func:`workflows.demo.run_demo` (the README's first command after set-up) in WORK
(default: a temporary folder) and prints the seconds of each step, the total and the
accuracy the demo measured against the simulator's truth (``evaluation.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from workflows.demo import run_demo

GOAL_S = 600.0
ACCURACY_KEYS = ("recall", "recall_all", "precision", "duplicates", "length_rel_err_mean", "width_rel_err_mean",
                 "localization_mm_mean", "mesh_error_mm")


def main(argv: list[str] | None = None) -> int:
    """Run the demo once; print a table; write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=Path("bench_demo.json"))
    parser.add_argument("-w", "--work", type=Path, default=None)
    parser.add_argument("--scene", type=Path, default=None, help="simulator scene (default: the packaged one)")
    parser.add_argument("--scale", type=float, default=0.5)
    parser.add_argument("--max-images", type=int, default=None)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_demo_") as scratch:
        work = args.work or Path(scratch) / "demo"
        begin = time.perf_counter()
        steps = run_demo(work, scene=args.scene, scale=args.scale, max_images=args.max_images)
        total = time.perf_counter() - begin
        evaluation_path = work / "evaluation.json"
        evaluation = json.loads(evaluation_path.read_text()) if evaluation_path.exists() else {}
    print(f"\n{'step':<14}{'seconds':>10}{'share':>8}")
    for name, seconds in steps.items():
        print(f"{name:<14}{seconds:>10.1f}{seconds / total:>8.1%}")
    print(f"{'total':<14}{total:>10.1f}   goal < {GOAL_S:.0f} s: {'met' if total < GOAL_S else 'missed'}")
    accuracy = {key: evaluation.get(key) for key in ACCURACY_KEYS}
    for key, value in accuracy.items():
        print(f"  {key:<22} {value}")
    document = {"benchmark": "demo", "scale": args.scale, "steps_s": {k: round(v, 3) for k, v in steps.items()},
                "total_s": round(total, 3), "goal_s": GOAL_S, "met": total < GOAL_S, "accuracy": accuracy}
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
