"""Benchmark: the incremental projection's three modes (surf, mesh, off) on finished workspaces, in one run, and
whether crack ids hold across a rerun and a second inspection (issue 21).

usage: python tests/benchmarks/bench_projection.py OUT.json WORK [WORK ...] [--rounds N] [--second-demo WORK2]

Each WORK is a finished simulated job (``towerscan demo -w WORK [--scene ...]``: sfm/model, mesh/, segmentation/,
data/ground_truth.json). Per workspace, the modes run interleaved ``--rounds`` times (default 3) on the same
inputs, the best time of each kept (a one-second stage on a shared machine varies by a third from run to run),
and each mode's cracks are evaluated against the truth. Printed per mode: time and its ratio to ``off``,
``rays_cast / rays_full``, the pairs matched, segments linked, and recall, precision and duplicates; and the
issue's checks: duplicates and recall no worse than ``off``; ``rays_cast / rays_full`` at most 0.5 where
consecutive images overlap 60 % or more (the plan's achieved overlaps); time at most 1.1 times ``off``.

Ids: the default mode is rerun with the features of one image removed (the middle one of those with cracks,
in flight order), the first run's ``cracks.json`` as the replaced file; every true crack found by both runs
must carry the same id. With ``--second-demo WORK2``, a second inspection of the demo's scene is simulated and
run in WORK2 (unless it is there already) with crack C grown 20 % in length at its wider end, and projected with
the first WORK's cracks as the previous inspection: every true crack found in both keeps its id, and the
report's comparison (``reports.compare``) must call C grown and the others unchanged.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from pipeline.job import load_job
from projection.evaluate import evaluate_files
from projection.stage import ProjectionOptions, mesh_file, project_cracks
from reconstruction.frames import read_selected
from reports.compare import GROWN, UNCHANGED, compare
from workflows.demo import packaged_scene, run_demo

MODES = ("surf", "mesh", "off")
GROWTH = 0.2
"""How much longer the second inspection's crack C is."""


def _inputs(work: Path) -> dict[str, Any]:
    job = load_job(work / "job.yaml")
    times = {frame.name: frame.time for frame in read_selected(work / "frames" / "selected.csv")}
    return {"model_dir": work / "sfm" / "model", "mesh_path": mesh_file(work / "mesh"),
            "structure": job.structure, "image_dir": work / "frames" / "images", "capture_times": times,
            "stage_options": job.stages.get("projection") or {}}


def _project(inputs: dict[str, Any], features: Path, out: Path, mode: str, **extra: Any) -> float:
    begin = time.perf_counter()
    project_cracks(inputs["model_dir"], inputs["mesh_path"], features, out, inputs["structure"],
                   ProjectionOptions(**inputs["stage_options"] | {"incremental": mode}), image_dir=inputs["image_dir"],
                   capture_times=inputs["capture_times"], **extra)
    return time.perf_counter() - begin


def _found_ids(evaluation: dict[str, Any]) -> dict[str, list[str]]:
    """Truth id -> the detected ids the evaluation matched to it (found cracks only)."""
    return {row["truth_id"]: row["detected_ids"] for row in evaluation["cracks"] if row["detected_ids"]}


def _overlap(work: Path) -> float:
    """The smaller of the plan's achieved horizontal and vertical overlaps between consecutive images."""
    derived = json.loads((work / "plan" / "plan.json").read_text())["derived"]["overlap"]
    return min(derived.get("horizontal_achieved", derived["horizontal"]),
               derived.get("vertical_achieved", derived["vertical"]))


def bench_modes(work: Path, scratch: Path, rounds: int) -> dict[str, Any]:
    """The three modes on one workspace: best times, stats, evaluations and the issue's checks."""
    inputs = _inputs(work)
    truth = work / "data" / "ground_truth.json"
    best = dict.fromkeys(MODES, math.inf)
    for _ in range(rounds):
        for mode in MODES:
            best[mode] = min(best[mode], _project(inputs, work / "segmentation", scratch / mode, mode))
    rows = {}
    for mode in MODES:
        stats = json.loads((scratch / mode / "stats.json").read_text())
        evaluation = evaluate_files(scratch / mode / "cracks.json", truth, scratch / mode / "evaluation.json")
        rows[mode] = {"seconds": round(best[mode], 3), "time_ratio": round(best[mode] / best["off"], 3),
                      "rays_cast": stats["rays_cast"], "rays_full": stats["rays_full"],
                      "rays_ratio": round(stats["rays_cast"] / max(stats["rays_full"], 1), 3),
                      **{key: stats[key] for key in ("overlap_pairs", "homography_pairs", "mesh_pairs",
                                                     "matched_segments", "linked_segments", "linked_points",
                                                     "duplicates_skipped", "cracks", "images")},
                      **{key: evaluation[key] for key in ("recall", "recall_all", "precision", "duplicates")}}
    overlap = _overlap(work)
    checks = {}
    for mode in ("surf", "mesh"):
        row, off = rows[mode], rows["off"]
        checks[mode] = {"recall_not_worse": row["recall"] >= off["recall"] and row["recall_all"] >= off["recall_all"],
                        "duplicates_not_worse": row["duplicates"] <= off["duplicates"],
                        "rays_ratio_le_0.5": row["rays_ratio"] <= 0.5 if overlap >= 0.6 else None,
                        "time_le_1.1x": row["time_ratio"] <= 1.1}
    return {"workspace": str(work), "overlap_achieved": round(overlap, 3), "modes": rows, "checks": checks}


def ids_after_one_image_removed(work: Path, scratch: Path, mode: str) -> dict[str, Any]:
    """Rerun without one image's features (the first run's cracks.json as the replaced file): same ids?"""
    inputs = _inputs(work)
    truth = work / "data" / "ground_truth.json"
    first, fewer, second = scratch / "ids_first", scratch / "ids_fewer", scratch / "ids_second"
    _project(inputs, work / "segmentation", first, mode)
    documents = sorted(work.glob("segmentation/*.features.json"))
    cracked = [path for path in documents if json.loads(path.read_text()).get("segments")]
    names = {json.loads(path.read_text())["image"]: path for path in cracked}
    ordered = sorted(names, key=lambda name: (inputs["capture_times"].get(name) or "", name))
    removed = ordered[len(ordered) // 2]
    fewer.mkdir(parents=True, exist_ok=True)
    for path in documents:
        if path != names[removed]:
            shutil.copy2(path, fewer / path.name)
    _project(inputs, fewer, second, mode, previous_path=first / "cracks.json")
    before = _found_ids(evaluate_files(first / "cracks.json", truth, first / "evaluation.json"))
    after = _found_ids(evaluate_files(second / "cracks.json", truth, second / "evaluation.json"))
    common = sorted(set(before) & set(after))
    kept = {truth_id: before[truth_id] == after[truth_id] for truth_id in common}
    return {"removed_image": removed, "found_both": common, "ids_before": before, "ids_after": after,
            "ids_kept": all(kept.values()) and bool(kept)}


def grown_scene(scene: Path, crack_id: str, growth: float, out: Path) -> Path:
    """The demo's scene with crack ``crack_id`` longer by ``growth`` of its length at its wider end, its end
    segment extended at the end's width (surface coordinates: azimuth degrees and height metres on the scene's
    cylinder). The wider end: the demo's C tapers from 1.5 to 0.4 mm, and a 0.4 mm tip at its 0.96 mm GSD is
    found over only part of its length (+27 of 124 mm when grown there), which measures the segmentation's
    resolution, not whether the comparison sees growth."""
    document = yaml.safe_load(scene.read_text())
    radius = float(document["structure"].get("base_radius_m") or document["structure"]["radius_m"])
    crack = next(c for c in document["cracks"] if str(c["id"]) == crack_id)
    points = [[float(a), float(h)] for a, h in crack["points"]]
    widths = crack.get("width_mm")
    widths = [float(w) for w in widths] if isinstance(widths, list) else None
    if widths is not None and widths[0] > widths[-1]:  # grow at the start: reverse, extend, reverse back
        points, widths = points[::-1], widths[::-1]
        reverse = True
    else:
        reverse = False

    def metres(p: list[float], q: list[float]) -> float:
        return math.hypot(math.radians(q[0] - p[0]) * radius, q[1] - p[1])

    length = sum(metres(p, q) for p, q in zip(points[:-1], points[1:], strict=True))
    last, before = points[-1], points[-2]
    stretch = growth * length / metres(before, last)
    points.append([last[0] + stretch * (last[0] - before[0]), last[1] + stretch * (last[1] - before[1])])
    if widths is not None:
        widths.append(widths[-1])
    if reverse:
        points, widths = points[::-1], widths[::-1]
    crack["points"] = points
    if widths is not None:
        crack["width_mm"] = widths
    out.write_text(yaml.safe_dump(document, sort_keys=False))
    return out


def second_inspection(first: Path, second: Path, scratch: Path, mode: str) -> dict[str, Any]:
    """The demo's scene flown again with crack C grown; projected with the first's cracks as the previous
    inspection: ids kept, C grown, the rest unchanged."""
    if not (second / "sfm" / "model").is_dir():
        scene = grown_scene(packaged_scene(), "C", GROWTH, scratch / "grown_scene.yaml")
        run_demo(second, scene=scene)
    previous = scratch / "first_inspection"
    _project(_inputs(first), first / "segmentation", previous, mode)
    now = scratch / "second_inspection"
    _project(_inputs(second), second / "segmentation", now, mode,
             previous_inspection_path=previous / "cracks.json")
    before = _found_ids(evaluate_files(previous / "cracks.json", first / "data" / "ground_truth.json",
                                       previous / "evaluation.json"))
    after = _found_ids(evaluate_files(now / "cracks.json", second / "data" / "ground_truth.json",
                                      now / "evaluation.json"))
    changes = compare(json.loads((now / "cracks.json").read_text())["cracks"],
                      json.loads((previous / "cracks.json").read_text())["cracks"])
    by_truth = {truth_id: ids[0] for truth_id, ids in after.items() if len(ids) == 1}
    status = {c.current["id"]: (c.status, c.length_change_mm) for c in changes if c.current is not None}
    common = sorted(set(before) & set(after))
    grown_id = by_truth.get("C")
    return {"ids_before": before, "ids_after": after, "ids_kept": bool(common) and all(
                before[t] == after[t] for t in common),
            "status": {cid: s for cid, (s, _) in status.items()},
            "length_change_mm": {cid: round(d, 1) for cid, (_, d) in status.items() if d is not None},
            "grown_reported": grown_id is not None and status.get(grown_id, ("",))[0] == GROWN,
            "others_unchanged": all(s == UNCHANGED for cid, (s, _) in status.items() if cid != grown_id)}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the tables; write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("works", type=Path, nargs="+")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--second-demo", type=Path, default=None,
                        help="workspace of the demo's scene flown again with crack C grown (made if absent)")
    args = parser.parse_args(argv)
    default = ProjectionOptions().incremental
    results: dict[str, Any] = {"default_mode": default, "scenes": []}
    with tempfile.TemporaryDirectory(prefix="bench_projection_") as scratch_dir:
        scratch = Path(scratch_dir)
        for k, work in enumerate(args.works):
            scene = bench_modes(work, scratch / f"{k}_modes", args.rounds)
            scene["ids_one_image_removed"] = ids_after_one_image_removed(work, scratch / f"{k}_ids", default)
            results["scenes"].append(scene)
            print(f"\n{work} (consecutive overlap {scene['overlap_achieved']:.2f})")
            print(f"{'mode':5} {'s':>6} {'x off':>6} {'rays':>9} {'ratio':>6} {'pairs':>6} {'H':>4} {'mesh':>5} "
                  f"{'linked seg':>10} {'recall':>6} {'prec':>5} {'dups':>4}")
            for mode, row in scene["modes"].items():
                print(f"{mode:5} {row['seconds']:6.2f} {row['time_ratio']:6.2f} {row['rays_cast']:9d} "
                      f"{row['rays_ratio']:6.2f} {row['overlap_pairs']:6d} {row['homography_pairs']:4d} "
                      f"{row['mesh_pairs']:5d} {row['linked_segments']:4d}/{row['matched_segments']:<5d} "
                      f"{row['recall']:6.2f} {row['precision']:5.2f} {row['duplicates']:4d}")
            for mode, checks in scene["checks"].items():
                print(f"  {mode}: " + ", ".join(f"{name} {value}" for name, value in checks.items()))
            removed = scene["ids_one_image_removed"]
            print(f"  one image removed ({removed['removed_image']}): ids kept {removed['ids_kept']} "
                  f"for {removed['found_both']}")
        if args.second_demo is not None:
            second = second_inspection(args.works[0], args.second_demo, scratch, default)
            results["second_inspection"] = second
            print(f"\nsecond inspection (crack C grown {GROWTH:.0%}): ids kept {second['ids_kept']}, "
                  f"grown reported {second['grown_reported']}, others unchanged {second['others_unchanged']}; "
                  f"status {second['status']}, length change mm {second['length_change_mm']}")
    args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
