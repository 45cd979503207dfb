"""A video job: sampled at a rate, keyframes chosen with reasons, positions from the flight log or the SRT."""

from __future__ import annotations

import csv
import json
from datetime import UTC, datetime, timedelta

import cv2
import numpy as np

from geometry.geodesy import enu_to_wgs84
from pipeline.commands import reconstruct
from tests.test_recon_synth import REFERENCE, intrinsics, render, texture, tower_pose

STRUCTURE = {"type": "cylinder", "base_radius_m": 1.75, "height_m": 3.0, "reference": REFERENCE}
CAMERA = {"sensor_width_mm": 4.8, "sensor_height_mm": 3.6, "width_px": 320, "height_px": 240, "focal_mm": 4.2}
FPS = 20.0


def write_flight(tmp_path):
    """Two passes along the section (0.25 deg per frame), up, and back; a 20 fps mp4, its log and its SRT."""
    tex, intr = texture(8), intrinsics()
    poses = [tower_pose(5 + 0.25 * k, 1.35) for k in range(100)] + [tower_pose(30 - 0.25 * k, 1.65)
                                                                      for k in range(100)]
    video = tmp_path / "flight.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (320, 240))
    for pose in poses:
        writer.write(cv2.cvtColor(render(tex, pose, intr), cv2.COLOR_GRAY2BGR))
    writer.release()
    start = datetime(2025, 6, 1, 9, 0, tzinfo=UTC)
    fixes = enu_to_wgs84(REFERENCE, np.array([p.centre for p in poses]) + np.random.default_rng(0).normal(
        0, 0.02, (len(poses), 3)))
    with open(tmp_path / "flight_log.csv", "w", newline="") as handle:
        out = csv.writer(handle)
        out.writerow(["image", "time_utc", "lat", "lon", "alt_m", "yaw_deg", "gimbal_pitch_deg"])
        for k, (lat, lon, alt) in enumerate(fixes):
            out.writerow([f"frame_{k:06d}.jpg", (start + timedelta(seconds=k / FPS)).isoformat(), lat, lon, alt,
                          0.0, 0.0])
    blocks = []
    for k, (lat, lon, alt) in enumerate(fixes):
        t0, t1 = k / FPS, (k + 1) / FPS
        stamp = [f"00:00:{int(t):02d},{round((t % 1) * 1000):03d}" for t in (t0, t1)]
        blocks.append(f"{k + 1}\n{stamp[0]} --> {stamp[1]}\n[latitude: {lat:.9f}] [longitude: {lon:.9f}] "
                      f"[rel_alt: 1.0 abs_alt: {alt:.4f}]\n")
    (tmp_path / "flight.SRT").write_text("\n".join(blocks))
    return video, poses


def test_video_keyframes_reconstruct_and_explain_themselves(tmp_path):
    video, poses = write_flight(tmp_path)
    reconstruct(video, tmp_path / "work", structure=STRUCTURE, camera=CAMERA, flight_log=tmp_path / "flight_log.csv",
                stages={"frames": {"video_rate_hz": 10.0}, "sfm": {"gps_sigma_m": 0.02}}, until="sfm")
    rows = list(csv.DictReader((tmp_path / "work" / "frames" / "keyframes.csv").read_text().splitlines()))
    assert len(rows) == 100  # 200 frames at 20 fps sampled at 10 Hz
    kept = [r for r in rows if r["keyframe"] == "True"]
    assert 5 <= len(kept) <= 50 and all(r["reason"] for r in rows)
    stats = json.loads((tmp_path / "work" / "sfm" / "stats.json").read_text())
    assert stats["images_used"] == len(kept) and stats["registered"] >= 0.9 * len(kept)
    assert stats["georegistration"]["method"] == "gps+structure"
    # Positions from the flight log by frame name: the sfm stage saw one per keyframe.
    selected = (tmp_path / "work" / "frames" / "selected.csv").read_text().splitlines()
    assert all(line.split(",")[5] for line in selected[1:])


def test_srt_positions_match_the_flight_log(tmp_path):
    video, poses = write_flight(tmp_path)
    for source in ("srt", "log"):
        reconstruct(video, tmp_path / source, structure=STRUCTURE, camera=CAMERA,
                    flight_log=tmp_path / "flight_log.csv" if source == "log" else None,
                    srt=tmp_path / "flight.SRT" if source == "srt" else None,
                    stages={"frames": {"video_selection": "uniform", "uniform_count": 5}}, until="frames")
    by_srt = (tmp_path / "srt" / "frames" / "selected.csv").read_text().splitlines()[1:]
    by_log = (tmp_path / "log" / "frames" / "selected.csv").read_text().splitlines()[1:]
    assert len(by_srt) == len(by_log) == 5
    for a, b in zip(by_srt, by_log, strict=True):
        # SRT blocks are interpolated at the frame time (block mid-points): within a frame's motion of the log.
        xa, xb = np.array(a.split(",")[5:8], float), np.array(b.split(",")[5:8], float)
        assert np.linalg.norm(xa - xb) < 0.05
