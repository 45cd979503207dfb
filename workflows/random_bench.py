"""Random scenes through the whole chain: the benchmark every change is judged by (issue 22).

For each seed: draw the scene (``simulator.random_scene``), plan it, simulate the flight
at the benchmark's scale, write a job YAML; then run every job through the batch layer
(``workflows.batch``: one process per job locally, or Ray on a cluster), and score each
workspace against its truth. The summary gives the median and the worst scene of each
figure, so one lucky scene cannot carry a change and one bad scene cannot hide.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from core.atomic import write_text_atomic
from core.errors import StageFailed, UserError
from core.fanout import fan_out
from core.stats import mad_sigma
from core.workspace import Workspace
from core.yamlio import read_yaml
from flightplan.plan_stage import plan_inspection
from pipeline.chain import run_job_file
from reports.rating import classify, crack_class, width_classes
from simulator.random_scene import RandomSceneOptions, random_scene, write_random_scene
from simulator.simulate import simulate
from workflows.batch import JobResult, run_batch
from workflows.demo import evaluate_workspace, simulated_job_document

log = logging.getLogger(__name__)

EVALUATION_FIGURES = ("recall", "precision", "duplicates_resolvable", "length_rel_err_mean", "width_rel_err_mean",
                      "localization_mm_mean")
"""The figures taken as they are from each scene's ``evaluation.json``."""
SCENE_FIGURES = (*EVALUATION_FIGURES, "distractors_reported", "along_joint_found", "max_width_err",
                 "mean_width_err", "width_over_1_5x", "class_right", "class_above_unresolved",
                 "below_resolution_right")
"""Per scene: the evaluation's figures, the false cracks on distractors, the worst share found of a crack
beside a joint; over the found cracks at least ``WIDTH_MIN_GSD`` wide, the median absolute relative error
of their maximum and mean widths, and how many were reported at more than 1.5 times their true maximum;
over every found crack (issue 19), the share rated in its true class (default classes), how many flagged
below resolution were rated above it, and the share whose ``below_resolution`` is right (true maximum
under the job's ``width_floor_mm``)."""
WIDTH_MIN_GSD = 0.3
"""Cracks narrower than this (in GSD) are left out of the width figures (issue 19's bound)."""
HIGHER_IS_BETTER = {"recall", "precision", "along_joint_found", "class_right", "below_resolution_right"}
ABLATIONS: dict[str, dict[str, dict[str, Any]]] = {
    "edge-only widths": {"segmentation": {"widths": {"method": "edge"}}},
    "no 3-D joint filter": {"projection": {"joint_filter": False}},
    "joints without end evidence": {"projection": {"joint_probe_gsd": 0.0}},
    "joint ends seen to the frame's edge": {"projection": {"joint_frame_margin_px": 0.0}},
    "no image joint-line removal": {"segmentation": {"refine": {"joint_run_fraction": None}}},
    "no straight-line filter": {"segmentation": {"refine": {"line_max_angle_deg": None}}},
    "grid line filter at any length": {"segmentation": {"refine": {"line_min_span": 0.0}}},
    "no valley symmetry test": {"segmentation": {"refine": {"min_valley_symmetry": None}}},
    "no box-edge band": {"projection": {"edge_band_gsd": 0.0}},
    "no collinear join": {"projection": {"collinear_gap_ratio": 0.0}},
    "no length-to-width test": {"projection": {"min_length_to_width": 0.0}},
}
"""Per heuristic, the job's stage options that turn it off: each row of the ablation table reruns the chain
from the first stage it touches, on the baseline's reconstruction, and must show the heuristic earns its place."""
STAGE_ORDER = ("segmentation", "projection")


@dataclass(frozen=True)
class PreparedScene:
    """A simulated random scene and the job that processes it."""

    seed: int
    name: str
    scene_path: Path
    data_dir: Path
    job_path: Path
    crack_kinds: dict[str, str]


def prepare_scene(seed: int, root: Path, options: RandomSceneOptions) -> PreparedScene:
    """Draw, plan and simulate the scene of ``seed`` under ``root/scenes/seed-N/``; write its job YAML."""
    name = f"seed-{seed}"
    folder = Path(root) / "scenes" / name
    scene = write_random_scene(folder / "scene.yaml", seed, options)
    plan_inspection(scene.spec, folder / "plan", source=str(folder / "scene.yaml"))
    simulate(folder / "plan" / "plan.json", folder / "scene.yaml", folder / "data", scale=options.scale)
    job = simulated_job_document(scene.spec, name, "data/images", "data/flight_log.csv")
    job_path = write_text_atomic(folder / "job.yaml", yaml.safe_dump(job, sort_keys=False))
    return PreparedScene(seed, name, folder / "scene.yaml", folder / "data", job_path, scene.crack_kinds)


def _prepare(item: tuple[int, Path, RandomSceneOptions, bool]) -> PreparedScene:
    """:func:`prepare_scene` of one (seed, root, options, reuse): module-level, for the process pool.

    With ``reuse`` a scene already simulated under ``root`` is taken as it is (its kinds drawn again
    from the seed, which fixes them).
    """
    seed, root, options, reuse = item
    folder = Path(root) / "scenes" / f"seed-{seed}"
    if reuse and (folder / "job.yaml").exists() and (folder / "data" / "ground_truth.json").exists():
        return PreparedScene(seed, folder.name, folder / "scene.yaml", folder / "data", folder / "job.yaml",
                             random_scene(seed, options).crack_kinds)
    return prepare_scene(seed, root, options)


def score_scene(prepared: PreparedScene, workspace: Path) -> dict[str, Any]:
    """The scene's figures from its job's workspace (``None`` where the job wrote no cracks)."""
    result = evaluate_workspace(Workspace(workspace), prepared.data_dir, Path(workspace) / "evaluation.json")
    row: dict[str, Any] = {"seed": prepared.seed, "kinds": prepared.crack_kinds}
    if result is None:
        return row | dict.fromkeys(SCENE_FIGURES)
    row |= {key: result[key] for key in EVALUATION_FIGURES}
    row["distractors_reported"] = len(result["false_positives_on_distractors"])
    beside = [r["found_fraction"] for r in result["cracks"]
              if prepared.crack_kinds.get(r["truth_id"]) == "along_joint" and r["found_fraction"] is not None]
    row["along_joint_found"] = min(beside) if beside else None
    row["crack_widths"] = crack_width_rows(result, Workspace(workspace))
    scored = _width_scored(row["crack_widths"])
    row["max_width_err"] = float(np.median([abs(c["max_width_rel_err"]) for c in scored])) if scored else None
    means = [abs(c["mean_width_rel_err"]) for c in scored if c["mean_width_rel_err"] is not None]
    row["mean_width_err"] = float(np.median(means)) if means else None
    row["width_over_1_5x"] = _over_1_5x(row["crack_widths"])
    row |= _rating_figures(row["crack_widths"])
    row["false_positives"] = result["false_positives"]
    row["found_fraction"] = {r["truth_id"]: r["found_fraction"] for r in result["cracks"]}
    return row


def crack_width_rows(result: dict[str, Any], ws: Workspace) -> list[dict[str, Any]]:
    """Per found crack, its widths and rating as a report gives them (its widest detection's rated width,
    the default classes): true and detected max, the relative errors of max and mean, true and rated class,
    whether it is flagged below resolution and whether that flag is right (true max under the job's
    ``width_floor_mm``); ``gsd_mm`` is the job's (what its report rates by), ``truth_gsd_mm`` the
    evaluation's (what ``WIDTH_MIN_GSD`` is counted in)."""
    document = json.loads(ws.cracks_json.read_text(encoding="utf-8"))
    by_id = {str(c["id"]): c for c in document.get("cracks", [])}
    gsd_mm = float(document.get("gsd_mm") or result.get("gsd_mm") or 0.0)
    floor_mm = float(document.get("width_floor_mm") or gsd_mm)
    classes = width_classes()
    rows = []
    for row in result["cracks"]:
        mine = [by_id[i] for i in row["detected_ids"] if i in by_id]
        if not mine:
            continue
        unresolved = any(c.get("below_resolution") for c in mine)
        rows.append({"truth_id": row["truth_id"], "gsd_mm": gsd_mm, "truth_gsd_mm": float(result.get("gsd_mm") or 0.0),
                     "true_max_mm": float(row["max_width_mm"]),
                     "detected_max_mm": row.get("detected_max_width_mm"),
                     "max_width_rel_err": row.get("max_width_rel_err"),
                     "mean_width_rel_err": row.get("mean_width_rel_err"),
                     "true_class": classify(float(row["max_width_mm"]), classes).number,
                     "rated_class": max((crack_class(c, classes, gsd_mm) for c in mine),
                                        key=lambda c: c.number).number,
                     "below_resolution": unresolved,
                     "below_resolution_right": unresolved == (float(row["max_width_mm"]) < floor_mm)})
    return rows


def _width_scored(cracks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The cracks of :func:`crack_width_rows` whose widths are scored: measured, and at least
    ``WIDTH_MIN_GSD`` wide."""
    return [c for c in cracks if c["max_width_rel_err"] is not None
            and c["true_max_mm"] >= WIDTH_MIN_GSD * c["truth_gsd_mm"]]


def _over_1_5x(cracks: list[dict[str, Any]]) -> int:
    """How many of the cracks were reported at more than 1.5 times their true max."""
    return sum(1 for c in cracks if (c["max_width_rel_err"] or 0.0) > 0.5)


def _rating_figures(cracks: list[dict[str, Any]]) -> dict[str, float | int | None]:
    """Over a scene's found cracks (:func:`crack_width_rows`): the share rated in the truth's class, how many
    below resolution were rated above it, the share whose ``below_resolution`` flag is right."""
    if not cracks:
        return {"class_right": None, "class_above_unresolved": None, "below_resolution_right": None}
    return {"class_right": float(np.mean([c["rated_class"] == c["true_class"] for c in cracks])),
            "class_above_unresolved": sum(c["below_resolution"] and c["rated_class"] > c["true_class"]
                                          for c in cracks),
            "below_resolution_right": float(np.mean([c["below_resolution_right"] for c in cracks]))}


CRACK_FIGURES = ("cracks_found", "cracks_width_scored", "max_within_20pct", "mean_within_15pct", "over_1_5x",
                 "class_right", "class_above_unresolved", "below_resolution_right")
"""Issue 19's must-show, pooled over every found crack of every scene: of those at least ``WIDTH_MIN_GSD``
wide, the share whose max width is within 20 % and whose mean is within 15 %; over all found cracks, how
many were reported above 1.5 times their true max, the share rated in the true class, how many flagged
below resolution were rated above it, and the share whose flag is right."""


ERROR_BANDS_PX = (0.5, 1.0, 2.0, float("inf"))
"""Upper ends of the bands of a crack's measured max width (px) that :func:`width_error_by_band` reports:
those of ``projection.measure.CALIBRATED_WIDTH_ERROR``, which a run on calibration seeds sets."""


def width_error_by_band(rows: list[dict[str, Any]]) -> list[dict[str, float | int | None]]:
    """Per band of measured max width in pixels (:data:`ERROR_BANDS_PX`), over every found crack of every
    scene row: how many, and the relative error of their max width as one robust sigma (1.4826 times the
    median absolute error about zero), the chain's calibrated error at that width."""
    cracks = [c for row in rows for c in row.get("crack_widths") or [] if c["max_width_rel_err"] is not None
              and c["gsd_mm"] > 0]
    bands, lower = [], 0.0
    for upper in ERROR_BANDS_PX:
        errors = [c["max_width_rel_err"] for c in cracks if lower < c["detected_max_mm"] / c["gsd_mm"] <= upper]
        bands.append({"upper_px": upper, "cracks": len(errors),
                      "sigma": mad_sigma(np.array(errors)) if errors else None})
        lower = upper
    return bands


def pooled_crack_figures(rows: list[dict[str, Any]]) -> dict[str, float | int | None]:
    """:data:`CRACK_FIGURES` over the ``crack_widths`` of every scene row."""
    cracks = [c for row in rows for c in row.get("crack_widths") or []]
    scored = _width_scored(cracks)
    means = [c for c in scored if c["mean_width_rel_err"] is not None]
    return {"cracks_found": len(cracks), "cracks_width_scored": len(scored),
            "max_within_20pct": float(np.mean([abs(c["max_width_rel_err"]) <= 0.20 for c in scored]))
            if scored else None,
            "mean_within_15pct": float(np.mean([abs(c["mean_width_rel_err"]) <= 0.15 for c in means]))
            if means else None,
            "over_1_5x": _over_1_5x(cracks),
            **_rating_figures(cracks)}


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Median and worst over the scenes of each figure (worst: the lowest recall, the highest error)."""
    summary: dict[str, dict[str, float | None]] = {}
    for key in SCENE_FIGURES:
        values = [row[key] for row in rows if row.get(key) is not None]
        if not values:
            summary[key] = {"median": None, "worst": None, "scenes": 0}
            continue
        worst = min(values) if key in HIGHER_IS_BETTER else max(values)
        summary[key] = {"median": float(np.median(values)), "worst": float(worst), "scenes": len(values)}
    return summary


def _merged(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``override``'s keys set, nested dictionaries merged key by key."""
    out = dict(base)
    for key, value in override.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def run_ablation(prepared: list[PreparedScene], batch_dir: Path, name: str, stages: dict[str, Any],
                 root: Path, rerun_from: str | None = None) -> list[dict[str, Any]]:
    """Rerun each scene's chain with ``stages`` options from the first stage they touch; score each.

    ``rerun_from``: rerun from that stage instead (with no options: the code as it is now, on the
    baseline's earlier stages, to judge a change of code on the same scenes).

    The baseline workspace is copied with hard links (every stage writes its folder anew, atomically,
    so the baseline's files are never changed); the stages the options leave alone are up to date by
    the runner's hashes and are skipped, so an ablation costs segmentation and projection only.
    """
    slug = name.replace(" ", "-").replace("/", "-")
    first = rerun_from or next(stage for stage in STAGE_ORDER if stage in stages)
    rerun = {"logs", *STAGE_ORDER[STAGE_ORDER.index(first):], "report"}  # written anew, not linked
    rows = []
    for scene in prepared:
        baseline = batch_dir / scene.name
        if not (baseline / "manifest.json").exists():
            continue
        workspace = Path(root) / "ablations" / slug / scene.name
        if workspace.exists():
            shutil.rmtree(workspace)
        shutil.copytree(baseline, workspace, copy_function=os.link,
                        ignore=lambda folder, names, top=baseline: [n for n in names if Path(folder) == top
                                                                    and n in rerun])
        copy = Workspace(workspace)
        manifest = copy.load_manifest()  # the stages to rerun are not in the copy: neither is their record
        manifest["stages"] = {k: v for k, v in manifest.get("stages", {}).items() if k not in rerun}
        copy.save_manifest(manifest)  # atomically, so the baseline's manifest (a hard link) is left as it was
        job, _ = read_yaml(scene.job_path)
        job["stages"] = _merged(job.get("stages") or {}, stages)
        job_path = write_text_atomic(scene.job_path.with_name(f"job-{slug}.yaml"),
                                     yaml.safe_dump(job, sort_keys=False))
        try:
            run_job_file(job_path, workspace, rerun_from=first, until="projection")
        except (UserError, StageFailed) as err:
            log.warning("ablation %s, scene %s: %s", name, scene.name, err)
        rows.append(score_scene(scene, workspace))
    return rows


def run_random_benchmark(seeds: list[int], root: Path, options: RandomSceneOptions, max_parallel: int = 1,
                         executor: str = "local", address: str | None = None,
                         ablations: dict[str, dict[str, Any]] | None = None, reuse: bool = False,
                         rerun_from: str | None = None) -> dict[str, Any]:
    """Prepare every seed's scene, run the jobs as one batch in ``root/batch/``, score and summarise them.

    ``ablations`` (name: stage options, default none): rows of the ablation table, each over every scene.
    ``reuse``: take the scenes (and the batch's finished stages) already under ``root``; ``rerun_from``:
    a row of the current code rerun from that stage on each scene's baseline workspace.
    """
    log.info("random scenes: drawing and simulating %d (seeds %s)", len(seeds), ", ".join(map(str, seeds)))
    prepared = fan_out(_prepare, [(seed, Path(root), options, reuse) for seed in seeds],
                       workers=os.cpu_count() or 1, name="simulate")
    jobs = [p.job_path for p in prepared]
    batch_dir = Path(root) / "batch"
    results: list[JobResult]
    if executor == "ray":
        from workflows.ray_executor import run_batch_ray

        results = run_batch_ray(jobs, batch_dir, address=address, max_parallel=max_parallel)
    else:
        results = run_batch(jobs, batch_dir, max_parallel=max_parallel)
    states = {r.job: r for r in results}
    rows = []
    for scene in prepared:
        row = score_scene(scene, batch_dir / scene.name)
        row["state"] = states[scene.name].state
        row["timings_s"] = states[scene.name].timings_s
        rows.append(row)
    document = {"benchmark": "random_scenes", "scale": options.scale, "seeds": seeds,
                "options": options.model_dump(mode="json"), "scenes": rows, "summary": summarise(rows),
                "cracks": pooled_crack_figures(rows), "width_error_by_band": width_error_by_band(rows),
                "ablations": {}}
    rows_of = dict(ablations or {})
    if rerun_from:
        rows_of[f"this code from {rerun_from}"] = {}
    for name, stages in rows_of.items():
        log.info("ablation: %s", name)
        ablated = run_ablation(prepared, batch_dir, name, stages, root,
                               rerun_from=rerun_from if not stages else None)
        document["ablations"][name] = {"stages": stages, "scenes": ablated, "summary": summarise(ablated),
                                       "cracks": pooled_crack_figures(ablated),
                                       "width_error_by_band": width_error_by_band(ablated)}
    write_text_atomic(Path(root) / "random_scenes.json", json.dumps(document, indent=2) + "\n")
    return document
