"""Chunked SfM (issue 9): the band plan, the band alignment, and a simulated tall section in two bands.

Real pycolmap runs (no mocks) on the mission simulator's rendering of an 11-row, 3-column
strip (2.5 m of a 4 m cylinder, 500 x 375 px), mapped at once and in two vertical bands on
two worker processes, both through the ``sfm`` stage (options, notes in ``sfm/stats.json``,
georegistration); then bands that share nothing, and single-threaded repeatability.
The alignment test uses COLMAP's synthetic scene with known poses.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import yaml

from core.errors import UserError
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from pipeline.commands import reconstruct
from reconstruction.chunks import _align, chunk_threads, join_model, plan_chunks
from reconstruction.mapping import CameraPrior, SfmOptions
from reconstruction.sfm import run_sfm
from reconstruction.similarity import Similarity, umeyama
from simulator.simulate import simulate
from tests.contracts import assert_conforms

SCENE = {
    "structure": {"type": "cylinder", "base_radius_m": 1.75, "height_m": 4.0,
                  "reference": {"lat": 32.99, "lon": 112.53, "alt_m": 150.0}},
    "camera": {"sensor_width_mm": 6.17, "sensor_height_mm": 4.63, "width_px": 2000, "height_px": 1500,
               "focal_mm": 4.5},
    # burst 1: one shot per stop, so the frames stage keeps every image and both runs see the same set.
    "mission": {"standoff_m": 0.7, "overlap": 0.6, "vertical_overlap": 0.6, "scheme": "vertical", "burst": 1},
    "region": {"azimuth_deg": [0, 20], "height_m": [0.3, 3.0]},
    "surface": {"seed": 7, "albedo": 0.55, "joints": [{"height_m": 1.5, "width_mm": 6.0}], "stains": 4},
    "simulation": {"gps_sigma_m": 0.02},
}
SFM = {"gps_sigma_m": 0.02}
CHUNKED = {**SFM, "chunk_height_m": 1.6, "chunk_overlap_m": 0.6, "chunk_workers": 2}
"""Rows are 0.27 m apart from 0.5 m to 3.0 m: two bands of 1.55 m, sharing the two rows in 0.6 m.
The lowest row is raised to 0.5 m (pitched down at the part's foot), 7 cm below the next."""


# ---- the band plan ---------------------------------------------------------------------------------------


def test_a_span_within_one_band_is_one_sorted_chunk():
    assert plan_chunks({"c": 2.0, "a": 0.0, "b": 1.0}, chunk_height_m=2.0, overlap_m=0.5) == [["a", "b", "c"]]
    assert plan_chunks({}, chunk_height_m=2.0, overlap_m=0.5) == []


def test_bands_are_equal_and_share_exactly_the_overlap():
    # Span 10 m, bands of at most 4 m sharing 1 m: ceil((10 - 1) / 3) = 3 bands of 4 m at 0, 3 and 6 m.
    heights = {f"r{h:02d}": float(h) for h in range(11)}
    assert plan_chunks(heights, chunk_height_m=4.0, overlap_m=1.0) == [
        ["r00", "r01", "r02", "r03", "r04"], ["r03", "r04", "r05", "r06", "r07"],
        ["r06", "r07", "r08", "r09", "r10"]]
    # Bands shrink to fit: span 10 m with at most 4.5 m sharing 1 m still needs 3 bands, now of 4 m each.
    assert plan_chunks(heights, chunk_height_m=4.5, overlap_m=1.0) == plan_chunks(heights, 4.0, 1.0)


def test_rows_in_the_overlap_are_in_both_bands_and_every_image_in_one():
    heights = {f"c{c}r{r}": 0.5 + 0.25 * r + 0.01 * c for r in range(20) for c in range(3)}
    chunks = plan_chunks(heights, chunk_height_m=2.0, overlap_m=0.6)
    assert [len(chunk) for chunk in chunks] == [24, 24, 24]  # span 4.77 m: ceil(4.17 / 1.4) = 3 bands of 1.99 m
    assert set().union(*chunks) == set(heights)
    assert all(chunk == sorted(chunk) for chunk in chunks)
    for lower, upper in zip(chunks, chunks[1:], strict=False):
        shared = set(lower) & set(upper)
        assert len(shared) == 6  # two rows of three columns
        assert max(heights[n] for n in lower) - min(heights[n] for n in upper) <= 0.6 + 1e-9


def test_zero_overlap_shares_only_an_image_on_the_edge():
    assert plan_chunks({"a": 0.0, "b": 1.0, "c": 2.0}, chunk_height_m=1.0, overlap_m=0.0) == [["a", "b"], ["b", "c"]]


@pytest.mark.parametrize("overlap", [1.0, 1.5, -0.1])
def test_an_overlap_not_below_the_band_height_is_a_user_error(overlap):
    with pytest.raises(UserError, match=r"sfm.chunk_overlap_m: .* below sfm.chunk_height_m \(1.0 m\)"):
        plan_chunks({"a": 0.0, "b": 3.0}, chunk_height_m=1.0, overlap_m=overlap)


def test_bands_mapped_at_once_share_the_cores():
    assert chunk_threads(4, workers=2, chunks=5) == 2
    assert chunk_threads(4, workers=2, chunks=1) == 4
    assert chunk_threads(1, workers=2, chunks=5) == 1  # single-threaded stays single-threaded


def _one_column(count: int) -> pycolmap.Reconstruction:
    """COLMAP's synthetic scene with its cameras moved onto one vertical line, all facing north."""
    model = pycolmap.synthesize_dataset(pycolmap.SyntheticDatasetOptions(
        num_rigs=1, num_cameras_per_rig=1, num_frames_per_rig=count, num_points3D=50))
    facing_north = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # rows: camera x, y, z in ENU
    for k, frame in enumerate(model.frames.values()):
        centre = np.array([0.0, -2.0, 0.3 * k])
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(facing_north), -facing_north @ centre)
    return model


def test_the_band_alignment_recovers_a_similarity_from_one_column_of_cameras():
    """Collinear centres leave the rotation about their line free; the points ahead on the axes fix it."""
    merged = _one_column(6)
    band = pycolmap.Reconstruction(merged)
    turn = np.radians(30)
    known = Similarity(2.5, np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]]),
                       np.array([1.0, -2.0, 3.0]))
    band.transform(pycolmap.Sim3d(known.matrix()))
    # One camera of the band mis-registered by half the column's height: RANSAC leaves it out.
    wrong = next(iter(band.frames.values()))
    wrong.rig_from_world = pycolmap.Rigid3d(wrong.rig_from_world.rotation,
                                            wrong.rig_from_world.translation + np.array([0.0, 2.0, 0.0]))
    names = sorted(image.name for image in merged.images.values())
    fit, stats = _align(band, merged, names, seed=0)
    assert stats["shared"] == 6 and stats["inliers"] == 5
    assert np.allclose(fit.then(known).matrix(), np.hstack([np.eye(3), np.zeros((3, 1))]), atol=1e-9)
    centres_only = umeyama(*(np.array([m.find_image_with_name(n).projection_center() for n in names[1:]])
                             for m in (band, merged)))
    assert not np.allclose(centres_only.rotation, known.rotation.T, atol=1e-3)  # what the axes add


def test_a_disjoint_model_joins_with_its_poses_and_points(tmp_path):
    """Two models of one mapping (disjoint images, one database's ids), the second already in the first's frame."""
    full = pycolmap.synthesize_dataset(pycolmap.SyntheticDatasetOptions(
        num_rigs=1, num_cameras_per_rig=1, num_frames_per_rig=10, num_points3D=80))
    first, second = pycolmap.Reconstruction(full), pycolmap.Reconstruction(full)
    frames = sorted(full.frames)
    for frame in frames[5:]:
        first.deregister_frame(frame)
    for frame in frames[:5]:
        second.deregister_frame(frame)
    first.write_binary(tmp_path)  # as the mapper leaves it: only its registered images
    kept = pycolmap.Reconstruction(tmp_path)
    second_points = [point.xyz for point in second.points3D.values()]
    added = join_model(kept, second)
    assert sorted(added) == sorted(second.images[i].name for i in second.reg_image_ids())
    assert kept.num_reg_images() == 10 and kept.num_points3D() == first.num_points3D() + len(second_points)
    for image in second.images.values():
        if image.has_pose:
            joined = kept.find_image_with_name(image.name)
            assert np.allclose(joined.cam_from_world().matrix(), image.cam_from_world().matrix())
    joined_points = np.array([point.xyz for point in kept.points3D.values()])
    assert all(np.min(np.linalg.norm(joined_points - xyz, axis=1)) < 1e-12 for xyz in second_points)


def test_chunked_mapping_without_positions_names_the_option(tmp_path):
    prior = CameraPrior(400, 300, 300.0, 300.0, True)
    names = ["a.jpg", "b.jpg", "c.jpg"]
    with pytest.raises(UserError, match=r"sfm.chunk_height_m: .*3 of 3 image\(s\) have none"):
        run_sfm(tmp_path, names, dict.fromkeys(names, prior), tmp_path / "work", {},
                SfmOptions(chunk_height_m=2.0))
    assert not (tmp_path / "work" / "database.db").exists()  # refused before any extraction


# ---- a simulated tall section, mapped at once and in two bands ------------------------------------------------


@pytest.fixture(scope="module")
def section(tmp_path_factory) -> Path:
    """33 rendered stops (11 rows x 3 columns), their flight log and the true cameras."""
    root = tmp_path_factory.mktemp("tall")
    scene = root / "scene.yaml"
    scene.write_text(yaml.safe_dump(SCENE, sort_keys=False))
    plan = write_plan(make_plan(load_inspection_spec(scene)), root / "plan.json")
    simulate(plan, scene, root / "data", scale=0.25)
    return root


def _run(section: Path, name: str, sfm: dict) -> Path:
    spec = load_inspection_spec(section / "scene.yaml")
    work = section / name
    reconstruct(section / "data" / "images", work, structure=spec.structure.model_dump(),
                camera=spec.camera.model_dump(), flight_log=section / "data" / "flight_log.csv",
                stages={"sfm": sfm}, until="sfm")
    return work


@pytest.fixture(scope="module")
def runs(section):
    return _run(section, "single", SFM), _run(section, "chunked", CHUNKED)


def _centres(work: Path) -> dict[str, np.ndarray]:
    model = pycolmap.Reconstruction(work / "sfm" / "model")
    return {img.name: img.projection_center() for img in model.images.values() if img.has_pose}


def _aligned_errors_mm(source: dict[str, np.ndarray], target: dict[str, np.ndarray]) -> np.ndarray:
    """Centre distances after the least-squares similarity taking ``source`` onto ``target`` (common names)."""
    names = sorted(source.keys() & target.keys())
    x, y = np.array([source[n] for n in names]), np.array([target[n] for n in names])
    return 1000 * np.linalg.norm(umeyama(x, y).apply(x) - y, axis=1)


def test_the_merged_model_registers_what_the_single_run_registers(runs):
    single, chunked = (json.loads((w / "sfm" / "stats.json").read_text()) for w in runs)
    assert_conforms(runs[1] / "sfm" / "stats.json")
    # All 33 stops: the two lowest rows, 7 cm apart, are two stops by their views (until 2026-12-20 the
    # frames stage took them for bursts of one stop and kept 30).
    assert single["images_used"] == chunked["images_used"] == 33
    assert single["registered"] == chunked["registered"] == 33
    assert chunked["unregistered"] == [] and chunked["models"] == 1
    assert chunked["mean_reprojection_error_px"] < 1.0
    note = next(n for n in chunked["notes"] if n.startswith("chunked mapping: 2 bands"))
    assert "merged 2 of 2" in note
    assert {"map", "merge"} <= chunked["timings_s"].keys()
    # Georegistration sees one model either way (whether it is metric hangs on a 0.3 % bound that
    # this small section straddles: 0.33-0.39 % over runs, single or chunked).
    assert chunked["georegistration"]["method"] == single["georegistration"]["method"] == "gps+structure"


def test_the_merged_cameras_agree_with_the_single_run_and_the_truth(runs, section):
    """Tolerances: at 500 x 375 px one pixel covers 1.9 mm of the wall; the single run's centres are within
    1.6 mm of the truth after a similarity and the merged ones within 1.8 mm, 0.8 mm from the single run's
    (measured). 3 mm (1.6 px) leaves room for thread timing; a merge through a wrong band alignment is off
    by centimetres (a band mapped with its focal length free was 0.3-0.5 m off), and a final adjustment
    without a robust loss left one camera 4.7 mm off.
    """
    single, chunked = (_centres(w) for w in runs)
    assert single.keys() == chunked.keys()
    versus_single = _aligned_errors_mm(chunked, single)
    assert np.median(versus_single) < 1.0 and versus_single.max() < 3.0
    truth = pycolmap.Reconstruction(section / "data" / "truth")
    true = {img.name: img.projection_center() for img in truth.images.values()}
    for centres in (single, chunked):
        versus_truth = _aligned_errors_mm(centres, true)
        assert np.median(versus_truth) < 2.0 and versus_truth.max() < 3.0
    # Georegistered to ENU by GPS and the design radius, as any single run is (tests/test_recon_sfm.py).
    assert max(np.linalg.norm(chunked[n] - true[n]) for n in chunked) < 0.03


def test_bands_that_share_no_images_are_reported_and_the_larger_kept(section):
    work = _run(section, "apart", {**CHUNKED, "chunk_overlap_m": 0.0})
    stats = json.loads((work / "sfm" / "stats.json").read_text())
    assert stats["models"] == 2 and stats["registered"] + len(stats["unregistered"]) == 33
    assert any("not merged" in note and "widen sfm.chunk_overlap_m" in note for note in stats["notes"])
    assert stats["registered"] == max(stats["registered"], *stats["other_models"])


def test_single_threaded_chunked_sfm_is_repeatable(section):
    """With num_threads 1 every band, the triangulation and the adjustment are single-threaded: the same poses."""
    poses = []
    for attempt in range(2):
        model = pycolmap.Reconstruction(_run(section, f"repeat{attempt}", {**CHUNKED, "num_threads": 1}) / "sfm"
                                        / "model")
        poses.append({image.name: image.cam_from_world().matrix() for image in model.images.values()})
    assert poses[0].keys() == poses[1].keys() and len(poses[0]) == 33
    assert all(np.array_equal(poses[0][name], poses[1][name]) for name in poses[0])
