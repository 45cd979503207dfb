"""The ``simulate`` stage: render a planned mission over a scene, with everything the simulator knows.

``towerscan simulate PLAN.json --scene SCENE.yaml -o DATA/ [--video]`` (CONTRACTS.md)
writes into ``DATA/``:

- ``images/<waypoint id, 4 digits>_<shot, 1-based>.jpg`` (e.g. ``0007_2.jpg``: waypoint 7,
  second shot of its burst), with EXIF GPS; or, with ``video``, ``video.mp4`` whose
  frame i is called ``frame_<i, 6 digits>.jpg`` in the flight log and the truth;
- ``flight_log.csv``: one row per image or frame, GPS with the scene's ``gps_sigma_m`` noise;
- ``ground_truth.json`` (towerscan.cracks/1);
- ``truth/``: ``cameras.txt``, ``images.txt``, ``points3D.txt`` (the true cameras, COLMAP
  text) and ``structure.ply``; with ``masks``, ``truth/masks/<stem>.png`` (255 = crack);
- with ``training``, ``train/images|masks|labels/<stem>_r<row>_c<col>.png``: 341x227 patches,
  their masks and grid labels (``simulator.tiles``).

The camera and the route come from the plan; appearance, cracks and sensor effects from
the scene. Every file is written atomically; the same inputs give the same bytes.
"""

from __future__ import annotations

import logging
import math
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from core.atomic import atomic_path, write_bytes_atomic, write_json_atomic
from core.errors import UserError
from flightplan.plan import Plan, read_plan
from flightplan.spec import InspectionSpec, SimulationSpec
from geometry.mesh import structure_mesh, write_ply
from geometry.optics import Intrinsics, Pose, intrinsics_from_camera, pose_from_attitude
from simulator.cracks import build_crack, random_crack_specs
from simulator.exif import exif_bytes, with_exif
from simulator.flightlog import LogRow, at_time, gps_fixes, write_flight_log
from simulator.render import MASK_COVERAGE, Renderer, Rendering
from simulator.scene import check_same_structure, inspected_areas, load_scene, stain_area
from simulator.sensor import auto_exposure_gain, develop, encode_jpeg, vignetting
from simulator.tiles import patches
from simulator.trajectory import Timeline
from simulator.truth import ground_truth, write_colmap_model

log = logging.getLogger(__name__)

DEFAULT_START = datetime(2025, 6, 1, 9, 0, 0, tzinfo=UTC)
"""Take-off time of every simulated flight unless given: fixed, so outputs are reproducible."""


def _png(array: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", array)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


class _Writer:
    """Writes one rendered image or frame with its truth: mask, training patches, visibility."""

    def __init__(self, out_dir: Path, masks: bool, training: bool) -> None:
        self.out_dir, self.masks, self.training = out_dir, masks, training
        self.seen: dict[str, list[str]] = {}
        self.poses: list[tuple[str, Pose]] = []
        self.rows: list[LogRow] = []

    def truth(self, name: str, pose: Pose, rendering: Rendering, rgb: np.ndarray) -> None:
        stem = Path(name).stem
        self.poses.append((name, pose))
        for crack_id, count in rendering.crack_pixels.items():
            if count:
                self.seen.setdefault(crack_id, []).append(name)
        mask = rendering.coverage >= MASK_COVERAGE
        if self.masks:
            write_bytes_atomic(self.out_dir / "truth" / "masks" / f"{stem}.png", _png(mask.astype(np.uint8) * 255))
        if self.training:
            gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            for patch in patches(gray, mask):
                patch_name = f"{stem}_r{patch.row}_c{patch.col}.png"
                train = self.out_dir / "train"
                write_bytes_atomic(train / "images" / patch_name, _png(patch.image))
                write_bytes_atomic(train / "masks" / patch_name, _png(patch.mask.astype(np.uint8) * 255))
                write_bytes_atomic(train / "labels" / patch_name, _png(patch.labels.astype(np.uint8) * 255))


def _reference(spec: InspectionSpec, plan: Plan, scene_path: Path) -> dict[str, float]:
    reference = plan.reference or (spec.structure.reference.model_dump() if spec.structure.reference else None)
    if reference is None:
        raise UserError(f"{scene_path}: structure.reference is needed to write GPS positions")
    return reference


def _stills(renderer: Renderer, plan: Plan, intr: Intrinsics, sim: SimulationSpec, reference: dict[str, float],
            start: datetime, writer: _Writer, max_images: int | None) -> None:
    timeline = Timeline(plan)
    shots = timeline.shots()[:max_images]
    falloff = vignetting(intr.width, intr.height, intr.cx, intr.cy, sim.vignetting)
    blur_scale = intr.width / plan.camera.width_px
    blurred: set[str] = set()
    for wp in plan.waypoints:
        burst = [s.name for s in shots if s.waypoint is wp]
        count = round(sim.blur_fraction * len(burst))
        if count:
            rng = np.random.default_rng([sim.seed, wp.id, 1])
            blurred.update(rng.choice(burst, count, replace=False).tolist())
    for index, shot in enumerate(tqdm(shots, desc="simulate", unit="image", disable=None)):
        wp = shot.waypoint
        rng = np.random.default_rng([sim.seed, index])
        pose = pose_from_attitude(np.array([wp.x, wp.y, wp.z]), wp.heading_deg, wp.gimbal_pitch_deg)
        rendering = renderer.render(intr, pose, sim.samples_per_pixel)
        gain = auto_exposure_gain(rendering.radiance, sim.exposure_sigma, rng)
        blur = (float(rng.uniform(*sim.blur_px)) * blur_scale, float(rng.uniform(0.0, 180.0))) \
            if shot.name in blurred else None
        rgb = develop(rendering.radiance, gain, falloff, sim.noise_sigma, blur, rng)
        lat, lon, alt = gps_fixes(reference, pose.centre[None, :], sim.gps_sigma_m, rng)[0]
        time_utc = at_time(start, shot.time_s)
        jpeg = with_exif(encode_jpeg(rgb, sim.jpeg_quality), exif_bytes(lat, lon, alt, time_utc, plan.camera))
        write_bytes_atomic(writer.out_dir / "images" / shot.name, jpeg)
        writer.rows.append(LogRow(shot.name, time_utc, lat, lon, alt, wp.heading_deg, wp.gimbal_pitch_deg))
        writer.truth(shot.name, pose, rendering, rgb)


def _video(renderer: Renderer, plan: Plan, intr: Intrinsics, sim: SimulationSpec, reference: dict[str, float],
           start: datetime, writer: _Writer, max_images: int | None) -> None:
    timeline = Timeline(plan)
    times = timeline.frame_times(sim.video_fps)[:max_images]
    falloff = vignetting(intr.width, intr.height, intr.cx, intr.cy, sim.vignetting)
    standoff = float(plan.derived.standoff_m)
    exposure_s = 0.5 / sim.video_fps  # a 180-degree shutter
    path = writer.out_dir / "video.mp4"
    with atomic_path(path) as tmp:
        # VideoWriter picks the container from the extension, so it writes beside tmp first.
        staging = tmp.with_name(tmp.name + ".mp4")
        video = cv2.VideoWriter(str(staging), cv2.VideoWriter_fourcc(*"mp4v"), sim.video_fps, (intr.width, intr.height))
        try:
            for index, time_s in enumerate(tqdm(times, desc="simulate video", unit="frame", disable=None)):
                rng = np.random.default_rng([sim.seed, index])
                position, heading, pitch, velocity = timeline.state_at(float(time_s))
                pose = pose_from_attitude(position, heading, pitch)
                rendering = renderer.render(intr, pose, sim.samples_per_pixel)
                # The image streaks by the camera's own motion during the exposure, seen at the standoff.
                motion = pose.rotation @ velocity * exposure_s * intr.fx / standoff
                streak = float(math.hypot(motion[0], motion[1]))
                blur = (streak, math.degrees(math.atan2(motion[1], motion[0]))) if streak > 0.5 else None
                gain = auto_exposure_gain(rendering.radiance, sim.exposure_sigma / 4.0, rng)
                rgb = develop(rendering.radiance, gain, falloff, sim.noise_sigma, blur, rng)
                video.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                name = f"frame_{index:06d}.jpg"
                lat, lon, alt = gps_fixes(reference, position[None, :], sim.gps_sigma_m, rng)[0]
                writer.rows.append(LogRow(name, at_time(start, float(time_s)), lat, lon, alt, heading, pitch))
                writer.truth(name, pose, rendering, rgb)
        finally:
            video.release()
        staging.replace(tmp)


def simulate(plan_path: Path, scene_path: Path, out_dir: Path, video: bool = False, *, scale: float = 1.0,
             masks: bool = False, training: bool = False, random_cracks: int = 0, max_images: int | None = None,
             start_time: datetime = DEFAULT_START) -> Path:
    """Render the mission of ``plan_path`` over the scene ``scene_path`` into ``out_dir``; returns ``out_dir``.

    ``scale`` shrinks the camera's pixel grid (same field of view) for previews and tests;
    ``masks`` writes per-image crack masks; ``training`` cuts every image into labelled
    patches (and implies nothing else); ``random_cracks`` adds that many seeded random
    cracks (ids R1...) to the scene's, in its region, truth included; ``max_images`` stops
    after that many images or frames. Bad inputs are :class:`UserError`.
    """
    plan_path, scene_path, out_dir = Path(plan_path), Path(scene_path), Path(out_dir)
    spec, chart = load_scene(scene_path)
    plan = read_plan(plan_path)
    check_same_structure(spec, plan, scene_path, plan_path)
    reference = _reference(spec, plan, scene_path)
    sim = spec.simulation
    areas = inspected_areas(spec, chart)
    crack_specs = [*spec.cracks, *random_crack_specs(chart, areas, random_cracks, spec.surface.seed)]
    cracks = [build_crack(crack, chart, spec.surface.seed) for crack in crack_specs]
    renderer = Renderer(spec.structure, spec.surface, cracks, stain_area(areas, chart))
    full = intrinsics_from_camera(plan.camera, sim.distortion_k1)
    if video:
        intr = full.resized(*(max(1, round(v * scale)) for v in sim.video_size_px))
    else:
        intr = full.resized(max(1, round(full.width * scale)), max(1, round(full.height * scale)))
    writer = _Writer(out_dir, masks, training)
    log.info("simulating %s over %s: %d cracks, %d x %d px%s", plan_path.name, scene_path.name, len(cracks),
             intr.width, intr.height, ", video" if video else "")
    (_video if video else _stills)(renderer, plan, intr, sim, reference, start_time, writer, max_images)
    write_flight_log(out_dir / "flight_log.csv", writer.rows)
    gsd_mm = float(plan.derived.gsd_mm) * plan.camera.width_px / intr.width
    marks = [(mark.kind, prepared.path) for mark, prepared in zip(spec.surface.marks, renderer.marks, strict=True)]
    write_json_atomic(out_dir / "ground_truth.json", ground_truth(chart, cracks, writer.seen, reference, gsd_mm,
                                                                  marks))
    write_colmap_model(out_dir / "truth", intr, writer.poses)
    vertices, triangles, _ = structure_mesh(spec.structure)
    write_ply(out_dir / "truth" / "structure.ply", vertices, triangles)
    log.info("simulated %d %s into %s", len(writer.poses), "frames" if video else "images", out_dir)
    return out_dir
