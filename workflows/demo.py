"""``towerscan demo``: a synthetic inspection through every stage that exists.

Plans the packaged ``tower_section`` mission into ``WORK/plan/``, simulates the flight
into ``WORK/data/`` (images, flight log, ground truth), then runs the job's stage chain
in ``WORK/`` itself (``WORK/job.yaml``, ``manifest.json``, one folder per stage) and
prints the time of each step and, where the stages allow, the accuracy against truth.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import trimesh

from core.workspace import StageName, Workspace
from flightplan.plan_stage import plan_inspection, summary_rows
from flightplan.spec import InspectionSpec, load_inspection_spec
from pipeline.chain import run_job
from pipeline.job import JobSpec
from projection.evaluate import evaluate_files
from projection.stage import mesh_file
from simulator.simulate import simulate

log = logging.getLogger(__name__)


def packaged_scene(name: str = "tower_section") -> Path:
    """Path of an example scene shipped with towerscan."""
    return Path(str(resources.files("workflows") / "scenes" / f"{name}.yaml"))


def _timed(label: str, step: Callable[[], Any], timings: dict[str, float]) -> Any:
    start = time.perf_counter()
    result = step()
    timings[label] = time.perf_counter() - start
    log.info("demo: %s done in %.1f s", label, timings[label])
    return result


def simulated_job_document(spec: InspectionSpec, name: str, images: str, flight_log: str) -> dict[str, Any]:
    """The job YAML's content for a simulated flight: the scene's structure and camera, its images and log."""
    return {"name": name, "structure": spec.structure.model_dump(mode="json", exclude_none=True),
            # The mission's calibrated camera, as an engineer names the drone's: without it the focal length is
            # refined from the images, and a flat face cannot fix it (on the pier it came out 7x too long).
            "camera": spec.camera.model_dump(mode="json", exclude_none=True),
            "inputs": {"images": images, "flight_log": flight_log},
            "report": {"site": f"towerscan {name} (simulated)", "inspector": "towerscan demo"}}


def demo_job(spec: InspectionSpec, workspace: Path) -> JobSpec:
    """The job that processes the simulated flight in ``workspace/data``."""
    return JobSpec.model_validate(simulated_job_document(spec, "demo", "data/images", "data/flight_log.csv"),
                                  context={"base_dir": workspace})


def run_demo(workspace: Path, scene: Path | None = None, scale: float = 0.5,
             max_images: int | None = None) -> dict[str, float]:
    """Run the demo in ``workspace``; return the seconds spent per step.

    ``scale`` shrinks the simulated camera's pixel grid (0.5: 1000 x 750 px for the packaged
    scene, to keep the demo within minutes on 2 cores); ``max_images`` cuts the flight short.
    """
    scene = Path(scene) if scene else packaged_scene()
    workspace = Path(workspace).resolve()
    workspace.mkdir(parents=True, exist_ok=True)
    spec = load_inspection_spec(scene)
    timings: dict[str, float] = {}
    plan, _ = _timed("plan", lambda: plan_inspection(spec, workspace / "plan", source=str(scene)), timings)
    for key, value in summary_rows(plan):
        print(f"  {key:16} {value}")
    _timed("simulate", lambda: simulate(workspace / "plan" / "plan.json", scene, workspace / "data", scale=scale,
                                        masks=True, max_images=max_images), timings)
    ws = Workspace(workspace)
    manifest = run_job(demo_job(spec, workspace), ws)
    for name, record in manifest["stages"].items():
        timings[name] = float(record.get("duration_s") or 0.0)
    print("demo: time per step: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    result = evaluate_workspace(ws, workspace / "data", workspace / "evaluation.json")
    if result is not None:
        print("demo: accuracy against truth: " + ", ".join(
            f"{key} {_fmt(result[key])}" for key in ("recall", "precision", "duplicates", "duplicates_resolvable",
                                                    "length_rel_err_mean", "width_rel_err_mean",
                                                    "localization_mm_mean")))
        print(f"demo: mesh error median {result['mesh_error_mm']['median']:.2f} mm, "
              f"p95 {result['mesh_error_mm']['p95']:.2f} mm")
    report = ws.stage_dir(StageName.REPORT) / "report.pdf"
    if report.exists():
        print(f"demo: report {report} and model {report.with_name('model.glb')}")
    return timings


def evaluate_workspace(ws: Workspace, data_dir: Path, out_path: Path) -> dict[str, Any] | None:
    """Score a job's cracks and mesh against the simulated flight's truth in ``data_dir``; None without cracks."""
    if not ws.cracks_json.exists():
        return None
    mesh = mesh_file(ws.stage_dir(StageName.MESH))
    extra = {"mesh_error_mm": mesh_error_mm(mesh, data_dir / "truth" / "structure.ply")}
    return evaluate_files(ws.cracks_json, data_dir / "ground_truth.json", out_path, extra=extra)


def _fmt(value: float | int | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def mesh_error_mm(mesh_path: Path, truth_path: Path, samples: int = 50_000) -> dict[str, float]:
    """Distance from points sampled on the reconstructed mesh to the true surface: median and p95, mm."""
    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    truth = trimesh.load(truth_path, force="mesh", process=False)
    points, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(truth.vertices.astype(np.float32)),
                        o3d.core.Tensor(truth.faces.astype(np.uint32)))
    distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy() * 1000.0
    return {"median": float(np.median(distance)), "p95": float(np.percentile(distance, 95))}
