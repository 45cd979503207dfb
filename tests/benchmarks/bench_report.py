"""Benchmark: the whole report (PDF, GLB, CSV, GeoJSON) of a 500-crack workspace (goal: under a minute).

usage: python tests/benchmarks/bench_report.py [OUT.json] [--cracks N]
The workspace is simulated (tests/test_report_workspace.py): a 10 m cylinder, N cracks of
random position, direction and width, 20 small images with features, stats and a plan.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Run as a script from anywhere: the simulated workspace lives in the tests package at the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from pipeline.commands import report_workspace  # noqa: E402
from tests.test_report_workspace import CYLINDER, crack_entry, make_workspace  # noqa: E402


class _Phases(logging.Handler):
    """Collects the stage's 'report: <phase> in <s> s' log lines."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.phases: dict[str, float] = {}

    def emit(self, record: logging.LogRecord) -> None:
        match = re.fullmatch(r"report: (.+) in ([0-9.]+) s", record.getMessage())
        if match:
            self.phases[match[1]] = float(match[2])


def random_cracks(count: int, images: list[str], seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    cracks = []
    for index in range(count):
        azimuth, height = rng.uniform(0, 360), rng.uniform(0.5, 9.0)
        d_az, d_h = rng.normal(0, 4), rng.normal(0, 0.4)
        w0, w1 = np.sort(rng.lognormal(np.log(0.25), 0.7, 2))
        cracks.append(crack_entry(f"C{index + 1:04d}", CYLINDER, (azimuth, height), (azimuth + d_az, height + d_h),
                                  (float(w0), float(w1)), list(rng.choice(images, 2, replace=False))))
    return cracks


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("out", nargs="?", default="bench_report.json")
    parser.add_argument("--cracks", type=int, default=500)
    args = parser.parse_args(argv)
    phases = _Phases()
    logger = logging.getLogger("towerscan.report")
    logger.addHandler(phases)
    logger.setLevel(logging.INFO)
    with tempfile.TemporaryDirectory() as tmp:
        images = [f"IMG_{i:04d}.jpg" for i in range(20)]
        work = make_workspace(Path(tmp), cracks=random_cracks(args.cracks, images), images=len(images))
        start = time.perf_counter()
        written = report_workspace(work)
        total = time.perf_counter() - start
        sizes = {p.name: p.stat().st_size for p in written}
    print(f"{'phase':16} {'s':>8}")
    for name, seconds in phases.phases.items():
        print(f"{name:16} {seconds:8.2f}")
    print(f"{'total':16} {total:8.2f}   ({args.cracks} cracks; goal < 60 s)")
    print("  ".join(f"{name} {size / 1e6:.1f} MB" for name, size in sizes.items()))
    Path(args.out).write_text(json.dumps({"benchmark": "report", "cracks": args.cracks, "total_s": total,
                                          "phases_s": phases.phases, "bytes": sizes}, indent=2))
    return 0 if total < 60.0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
