"""Benchmark: batch throughput with 1 vs 2 parallel jobs on this machine (issue 9).

usage: python tests/benchmarks/bench_batch.py [OUT.json] [-w WORK] [--jobs 4] [--scale 0.2] [--images 12]

JOBS copies of one small simulated flight of the packaged tower section (every stage:
the shipped CNN, torch depth maps, mesh, projection, report) run as one batch with the
local executor three ways: one job at a time; two at a time as ``towerscan batch
--max-parallel 2`` runs them (each job its share of the cores, core.threads); and two
at a time with every job on all cores (``TOWERSCAN_THREADS`` and ``OMP_NUM_THREADS`` set
to the core count), which is what the share avoids. Rows: batch wall time, jobs per
hour, and the ratio to one at a time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from core.threads import THREADS_ENV
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from simulator.simulate import simulate
from workflows.batch import run_batch
from workflows.demo import packaged_scene

STRUCTURE = ("structure: {type: cylinder, base_radius_m: 1.75, height_m: 3.0, "
             "reference: {lat: 32.99, lon: 112.53, alt_m: 150.0}}")


def flight(work: Path, scale: float, images: int) -> Path:
    """One simulated flight (a shot per stop), cached in ``work/data``."""
    data = work / "data"
    if not (data / "flight_log.csv").exists():
        scene = packaged_scene()
        plan = make_plan(load_inspection_spec(scene))
        plan = replace(plan, waypoints=[replace(wp, shots=min(wp.shots, 1)) for wp in plan.waypoints])
        simulate(write_plan(plan, work / "plan.json"), scene, data, scale=scale, max_images=images)
    return data


def job_files(work: Path, data: Path, count: int) -> list[Path]:
    """``count`` job YAMLs over copies of the flight's images (each job reads its own folder)."""
    paths = []
    for index in range(count):
        images = work / f"images_{index}"
        if not images.exists():
            shutil.copytree(data / "images", images)
        path = work / f"job_{index}.yaml"
        path.write_text(f"{STRUCTURE}\nname: job_{index}\ninputs:\n  images: {images}\n"
                        f"  flight_log: {data / 'flight_log.csv'}\n")
        paths.append(path)
    return paths


def timed_batch(jobs: list[Path], batch_dir: Path, parallel: int, all_cores: bool) -> float:
    """Wall time of one batch; every job must finish. ``all_cores``: every job's libraries on every core."""
    saved = {name: os.environ.get(name) for name in (THREADS_ENV, "OMP_NUM_THREADS")}
    if all_cores:  # set by the user, so the batch leaves them (core.threads.share_environment)
        os.environ.update({name: str(os.cpu_count() or 1) for name in saved})
    try:
        begin = time.perf_counter()
        results = run_batch(jobs, batch_dir, max_parallel=parallel, retries=0)
        wall = time.perf_counter() - begin
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    failed = [r.job for r in results if r.state != "done"]
    if failed:
        raise SystemExit(f"bench_batch: jobs failed: {failed} (see {batch_dir})")
    return wall


def main(argv: list[str] | None = None) -> int:
    """Run the three batches; print a table; write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", type=Path, default=Path("bench_batch.json"))
    parser.add_argument("-w", "--work", type=Path, default=None)
    parser.add_argument("--jobs", type=int, default=4)
    parser.add_argument("--scale", type=float, default=0.2)
    parser.add_argument("--images", type=int, default=12)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as scratch:
        work = args.work or Path(scratch)
        data = flight(work, args.scale, args.images)
        cases = [("1 at a time", 1, False), ("2 at a time, shared cores", 2, False),
                 ("2 at a time, all cores each", 2, True)]
        rows = []
        jobs = job_files(work, data, args.jobs)
        for label, parallel, all_cores in cases:
            folder = work / f"batch_{parallel}{'_all' if all_cores else ''}"
            shutil.rmtree(folder, ignore_errors=True)
            wall = timed_batch(jobs, folder, parallel, all_cores)
            rows.append({"case": label, "parallel": parallel, "all_cores_each": all_cores, "wall_s": round(wall, 2),
                         "jobs_per_hour": round(3600 * args.jobs / wall, 1)})
            print(f"{label}: {wall:.1f} s", flush=True)
    base = rows[0]["wall_s"]
    print(f"\n{args.jobs} jobs of {args.images} images at scale {args.scale}, {os.cpu_count()} cores")
    print(f"{'case':<30}{'wall s':>9}{'jobs/h':>9}{'speed-up':>10}")
    for row in rows:
        row["speedup"] = round(base / row["wall_s"], 3)
        print(f"{row['case']:<30}{row['wall_s']:>9.1f}{row['jobs_per_hour']:>9.1f}{row['speedup']:>9.2f}x")
    document = {"benchmark": "batch", "jobs": args.jobs, "images": args.images, "scale": args.scale,
                "cores": os.cpu_count(), "rows": rows}
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
