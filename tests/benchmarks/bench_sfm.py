"""Benchmark of issue 4 on the mission simulator's tower section (/work/shared/scenes/tower_section.yaml).

Parts (``--parts``, default all):
- ``stills``: the burst mission with RTK-class GPS (sigma 0.02 m) and the design radius:
  registered share, mean reprojection error, worst camera centre and rotation error
  against the simulator's truth, scale error (goals: >= 98 %, <= 1 px, 3 cm, 0.3 deg, 0.3 %);
- ``gps``: the same model with GPS alone: the scale error reached, the predicted
  uncertainty, and a Monte-Carlo over re-drawn GPS noise of how often 2 sigma covers the truth;
- ``video``: the mission flown as 30 fps video: keyframes vs uniform sampling at the same
  count vs uniform at three times the count: registration rate, SfM time, fraction of
  the inspected surface seen by >= 2 registered images (goal: keyframes within 2 % of
  the dense coverage at <= 40 % of its SfM time, and above the same-count registration);
- ``timing``: SfM time per image at 25, 50 and 100 images with spatial matching.

``--scale`` shrinks the stills (1.0 = the scene's 2000 x 1500 camera) and
``--video-scale`` the 960 x 720 video, for a 2-core machine; ``--video-region`` flies
a smaller part of the section for the video. The simulated data are cached in WORK.

usage: python tests/benchmarks/bench_sfm.py [-w WORK] [--parts stills,gps,video,timing] [--scale 0.25]
       [--video-scale 0.5] [--video-region 0,30,0.9,1.5] [OUT.json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pycolmap
import yaml

from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from geometry.geodesy import wgs84_to_enu
from geometry.optics import Intrinsics, Pose, project
from geometry.structures import radius_at, round_normal, round_point
from pipeline.commands import reconstruct
from reconstruction.frames import read_selected
from reconstruction.georegister import GeoOptions, georegister
from reconstruction.mapping import SfmOptions
from reconstruction.sfm import run_sfm
from reconstruction.similarity import rotation_angle_deg, umeyama
from reconstruction.stage import camera_prior
from simulator.simulate import simulate

SCENE = Path("/work/shared/scenes/tower_section.yaml")


def simulated(work: Path, scene: Path, scale: float, video: bool) -> Path:
    """The simulator's data for ``scene`` (cached: reused when ``flight_log.csv`` exists)."""
    data = work / "data"
    if (data / "flight_log.csv").exists():
        return data
    work.mkdir(parents=True, exist_ok=True)
    write_plan(make_plan(load_inspection_spec(scene)), work / "plan.json")
    begin = time.perf_counter()
    simulate(work / "plan.json", scene, data, video=video, scale=scale)
    print(f"simulated {'video' if video else 'stills'} in {time.perf_counter() - begin:.0f} s", file=sys.stderr)
    return data


def truth_errors(model: pycolmap.Reconstruction, truth: pycolmap.Reconstruction) -> dict[str, float]:
    """Worst centre and rotation error and the scale error of a georegistered model against the truth."""
    centres, true_centres, angles = [], [], []
    for image in model.images.values():
        true = truth.find_image_with_name(image.name)
        centres.append(image.projection_center())
        true_centres.append(true.projection_center())
        angles.append(rotation_angle_deg(image.cam_from_world().rotation.matrix()
                                         @ true.cam_from_world().rotation.matrix().T))
    centres, true_centres = np.array(centres), np.array(true_centres)
    return {"centre_max_m": float(np.max(np.linalg.norm(centres - true_centres, axis=1))),
            "centre_median_m": float(np.median(np.linalg.norm(centres - true_centres, axis=1))),
            "rotation_max_deg": float(max(angles)), "rotation_median_deg": float(np.median(angles)),
            "scale_error": float(umeyama(centres, true_centres).scale - 1.0)}


def run_stills(work: Path, scale: float, structure: bool) -> dict:
    """Reconstruct the simulated burst mission; with or without the design radius."""
    spec = load_inspection_spec(SCENE)
    data = simulated(work / "stills", SCENE, scale, video=False)
    job = work / ("stills_radius" if structure else "stills_gps")
    begin = time.perf_counter()
    reconstruct(data / "images", job, structure=spec.structure.model_dump(), camera=spec.camera.model_dump(),
                flight_log=data / "flight_log.csv",
                stages={"sfm": {"gps_sigma_m": 0.02, "use_structure": structure}}, until="sfm")
    elapsed = time.perf_counter() - begin
    stats = json.loads((job / "sfm" / "stats.json").read_text())
    model = pycolmap.Reconstruction(job / "sfm" / "model")
    errors = truth_errors(model, pycolmap.Reconstruction(data / "truth"))
    geo = stats["georegistration"]
    return {"images_in": stats["images_in"], "images_used": stats["images_used"],
            "registered_share": stats["registered"] / stats["images_used"],
            "mean_reprojection_error_px": stats["mean_reprojection_error_px"], "points": stats["points"],
            "method": geo["method"], "metric": geo["metric"], "scale_uncertainty": geo["scale_uncertainty"],
            "rotation_uncertainty_deg": geo["rotation_uncertainty_deg"], **errors, "wall_s": elapsed,
            "sfm_timings_s": stats["timings_s"]}


def gps_coverage(work: Path, trials: int = 50) -> dict:
    """Re-draw sigma 0.02 m GPS on the stills model many times: how often does 2 sigma cover the scale error?"""
    data = work / "stills" / "data"
    truth = pycolmap.Reconstruction(data / "truth")
    model = pycolmap.Reconstruction(work / "stills_gps" / "sfm" / "model")
    names = [img.name for img in model.images.values()]
    centres = {img.name: img.projection_center() for img in model.images.values()}
    true = {n: truth.find_image_with_name(n).projection_center() for n in names}
    true_scale = umeyama(np.array([centres[n] for n in names]), np.array([true[n] for n in names])).scale
    rng = np.random.default_rng(0)
    errors, sigmas = [], []
    for trial in range(trials):
        gps = {n: true[n] + rng.normal(0, 0.02, 3) for n in names}
        result = georegister(centres, gps, np.zeros((0, 3)), options=GeoOptions(gps_sigma_m=0.02, seed=trial))
        errors.append(result.transform.scale / true_scale - 1.0)
        sigmas.append(result.scale_uncertainty)
    errors, sigmas = np.abs(np.array(errors)), np.array(sigmas)
    return {"trials": trials, "scale_error_median": float(np.median(errors)),
            "scale_error_p95": float(np.percentile(errors, 95)), "predicted_sigma_median": float(np.median(sigmas)),
            "covered_2sigma": float(np.mean(errors <= 2 * sigmas)), "metric_any": False}


def video_scene(work: Path, region: list[float]) -> Path:
    """The tower scene flying only ``region`` (az0, az1, h0, h1), written into ``work``."""
    scene = yaml.safe_load(SCENE.read_text())
    scene["region"] = {"azimuth_deg": region[:2], "height_m": region[2:]}
    scene["cracks"] = [c for c in scene.get("cracks", []) if c["id"] == "A"]
    path = work / "scene.yaml"
    work.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    return path


def surface_coverage(model: pycolmap.Reconstruction, truth: pycolmap.Reconstruction, scene: Path) -> float:
    """Fraction of the inspected region seen (inside the frame, facing) by >= 2 registered images (true poses)."""
    spec = load_inspection_spec(scene)
    a0, a1 = spec.region.azimuth_deg
    h0, h1 = spec.region.height_m
    az, h = np.meshgrid(np.linspace(a0, a1, 121), np.linspace(h0, h1, 61))
    points = round_point(spec.structure, az.ravel(), h.ravel())
    normals = round_normal(spec.structure, az.ravel())
    assert np.allclose(np.hypot(points[:, 0], points[:, 1]), radius_at(spec.structure, points[:, 2]))
    seen = np.zeros(len(points), int)
    for image in model.images.values():
        true = truth.find_image_with_name(image.name)
        camera = truth.cameras[true.camera_id]
        fx, fy, cx, cy = camera.params[:4]
        intr = Intrinsics(camera.width, camera.height, fx, fy, cx, cy)
        rotation = true.cam_from_world().rotation.matrix()
        pose = Pose(rotation, true.projection_center())
        pixels, depth = project(intr, pose, points)
        facing = np.einsum("ij,ij->i", normals, pose.centre - points) > 0
        inside = (depth > 0) & facing & (pixels[:, 0] >= 0) & (pixels[:, 0] < intr.width) \
            & (pixels[:, 1] >= 0) & (pixels[:, 1] < intr.height)
        seen += inside
    return float(np.mean(seen >= 2))


def run_video(work: Path, scale: float, region: list[float]) -> dict:
    """Keyframes vs uniform (same count) vs uniform (3x count) on the simulated video."""
    scene = video_scene(work / "video", region)
    spec = load_inspection_spec(scene)
    data = simulated(work / "video", scene, scale, video=True)
    truth = pycolmap.Reconstruction(data / "truth")
    rows = {}
    kinds = [("keyframes", {"video_selection": "keyframes"})]
    for name, frames in kinds + [("uniform_same", None), ("uniform_3x", None)]:
        if frames is None:
            count = rows["keyframes"]["images_used"] * (1 if name == "uniform_same" else 3)
            frames = {"video_selection": "uniform", "uniform_count": count}
        job = work / f"video_{name}"
        shutil.rmtree(job, ignore_errors=True)
        begin = time.perf_counter()
        reconstruct(data / "video.mp4", job, structure=spec.structure.model_dump(), camera=spec.camera.model_dump(),
                    flight_log=data / "flight_log.csv", stages={"frames": frames, "sfm": {"gps_sigma_m": 0.02}},
                    until="sfm")
        stats = json.loads((job / "sfm" / "stats.json").read_text())
        model = pycolmap.Reconstruction(job / "sfm" / "model")
        rows[name] = {"images_used": stats["images_used"], "registered": stats["registered"],
                      "registration_rate": stats["registered"] / stats["images_used"],
                      "sfm_s": stats["timings_s"]["total"], "wall_s": time.perf_counter() - begin,
                      "coverage_2views": surface_coverage(model, truth, scene), "matching": stats["matching"],
                      "metric": stats["georegistration"]["metric"]}
    key, dense, same = rows["keyframes"], rows["uniform_3x"], rows["uniform_same"]
    rows["goals"] = {"coverage_gap": dense["coverage_2views"] - key["coverage_2views"],
                     "time_ratio": key["sfm_s"] / dense["sfm_s"],
                     "beats_same_count": key["registration_rate"] >= same["registration_rate"]}
    return rows


def run_timing(work: Path) -> list[dict]:
    """SfM seconds per image at 25, 50, 100 of the stills (flight order, spatial matching)."""
    frames_dir = work / "stills_radius" / "frames"
    data = work / "stills" / "data"
    selected = {f.name: f for f in read_selected(frames_dir / "selected.csv")}
    spec = load_inspection_spec(SCENE)
    template = next(iter(selected.values()))
    log = {r.split(",")[0]: r for r in (data / "flight_log.csv").read_text().splitlines()[1:]}
    names = sorted(p.name for p in (data / "images").iterdir())
    reference = spec.structure.reference.model_dump()
    positions = {n: wgs84_to_enu(reference, np.array([float(v) for v in log[n].split(",")[2:5]])) for n in names}
    prior = camera_prior(template, spec.camera)
    rows = []
    for count in (25, 50, 100):
        subset = names[:count]
        begin = time.perf_counter()
        result = run_sfm(data / "images", subset, dict.fromkeys(subset, prior), work / f"timing_{count}",
                         positions, SfmOptions(matching="spatial"))
        elapsed = time.perf_counter() - begin
        rows.append({"images": count, "registered": len(result.registered), "sfm_s": elapsed,
                     "s_per_image": elapsed / count, **{f"{k}_s": v for k, v in result.timings_s.items()}})
    return rows


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="bench_sfm.json")
    parser.add_argument("-w", "--work", default="bench_sfm_work")
    parser.add_argument("--parts", default="stills,gps,video,timing")
    parser.add_argument("--scale", type=float, default=0.25)
    parser.add_argument("--video-scale", type=float, default=0.5)
    parser.add_argument("--video-region", default="0,30,0.9,1.5")
    args = parser.parse_args(argv)
    work, parts = Path(args.work), args.parts.split(",")
    report: dict = {"benchmark": "sfm", "scale": args.scale, "video_scale": args.video_scale}
    if "stills" in parts:
        report["stills_rtk_radius"] = run_stills(work, args.scale, structure=True)
        print(json.dumps({"stills_rtk_radius": report["stills_rtk_radius"]}, indent=1))
    if "gps" in parts:
        report["stills_gps_only"] = run_stills(work, args.scale, structure=False)
        report["gps_only_monte_carlo"] = gps_coverage(work)
        print(json.dumps({k: report[k] for k in ("stills_gps_only", "gps_only_monte_carlo")}, indent=1))
    if "video" in parts:
        report["video"] = run_video(work, args.video_scale, [float(v) for v in args.video_region.split(",")])
        print(json.dumps({"video": report["video"]}, indent=1))
    if "timing" in parts:
        report["timing"] = run_timing(work)
        print(f"{'images':>7} {'registered':>10} {'SfM s':>8} {'s/image':>8}")
        for row in report["timing"]:
            print(f"{row['images']:7d} {row['registered']:10d} {row['sfm_s']:8.1f} {row['s_per_image']:8.3f}")
    Path(args.out).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
