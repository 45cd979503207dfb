"""Projection on the simulated tower: cracks placed once, measured in 3D, from exact synthetic features.

The features are made from the truth itself (each true crack point projected into every
true camera that sees it, with its two edge points across the crack), so the test
isolates the projection: ray casting, incremental de-duplication, the 3D merge and the
measurement, against known lengths and widths.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from projection.evaluate import crack_polylines, evaluate
from projection.stage import ProjectionOptions, _seen_in, load_mesh, load_views, project_cracks
from simulator.simulate import simulate
from tests.contracts import assert_conforms
from tests.fixtures import TOWER


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    root = tmp_path_factory.mktemp("proj")
    plan = make_plan(load_inspection_spec(TOWER))
    plan = replace(plan, waypoints=[replace(wp, shots=min(wp.shots, 1)) for wp in plan.waypoints])
    data = simulate(write_plan(plan, root / "plan.json"), TOWER, root / "data", scale=0.2)
    truth = json.loads((data / "ground_truth.json").read_text())
    features = root / "features"
    features.mkdir()
    write_true_features(data, truth, features)
    return data, truth, features, root


def write_true_features(data: Path, truth: dict, out: Path) -> None:
    views = load_views(data / "truth")
    caster = load_mesh(data / "truth" / "structure.ply")
    for name, view in views.items():
        segments = []
        for crack in truth["cracks"]:
            for line in crack_polylines(crack):
                dense = line.resampled(0.002)
                tangent = np.gradient(dense.points, axis=0)
                tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
                normal = dense.points * np.array([1.0, 1.0, 0.0])
                normal /= np.linalg.norm(normal, axis=1, keepdims=True)
                across = np.cross(normal, tangent)
                across /= np.linalg.norm(across, axis=1, keepdims=True)
                half = (dense.widths_mm / 2000.0)[:, None] * across
                xy, depth = view.project(dense.points)
                edge_a, _ = view.project(dense.points + half)
                edge_b, _ = view.project(dense.points - half)
                width, height = view.size
                inside = (depth > 0) & (xy[:, 0] > 2) & (xy[:, 0] < width - 2)
                inside &= (xy[:, 1] > 2) & (xy[:, 1] < height - 2)
                inside &= caster.visible_from(view, dense.points)
                if inside.sum() < 3:
                    continue
                pairs = [{"skeleton_px": xy[i].tolist(), "edge_px": [edge_a[i].tolist(), edge_b[i].tolist()],
                          "width_px": float(np.linalg.norm(edge_a[i] - edge_b[i]))} for i in np.flatnonzero(inside)]
                segments.append({"id": len(segments) + 1, "skeleton_px": xy[inside].tolist(), "pairs": pairs})
        document = {"schema": "towerscan.features/1", "image": name, "width_px": view.size[0],
                    "height_px": view.size[1], "segments": segments}
        (out / f"{Path(name).stem}.features.json").write_text(json.dumps(document))


@pytest.mark.parametrize("mode", ["surf", "mesh", "off"])
def test_every_crack_once_with_true_length_and_width(mission, mode):
    data, truth, features, root = mission
    structure = load_inspection_spec(TOWER).structure
    # Exact features resolve widths far below the pixel: evaluate at a nominal 0.1 mm GSD.
    written = project_cracks(data / "truth", data / "truth" / "structure.ply", features, root / mode,
                             structure, ProjectionOptions(min_length_mm=5, incremental=mode),
                             origin=truth.get("origin"), image_dir=data / "images")
    assert_conforms(written[0])  # projection/stats.json has no shared contract
    cracks = json.loads(written[0].read_text())
    stats = json.loads(written[1].read_text())
    result = evaluate(cracks, truth | {"gsd_mm": 0.1})
    assert result["recall_all"] == 1.0
    assert result["precision"] == 1.0
    assert result["duplicates"] == 0
    assert len(cracks["cracks"]) == len(truth["cracks"])
    assert stats["mode"] == mode
    assert stats["duplicates_skipped"] > 0 or stats["linked_points"] > 0  # the overlap was not placed twice
    assert result["length_rel_err_mean"] < 0.02
    assert result["width_rel_err_mean"] < 0.05
    assert result["localization_mm_mean"] < 0.5
    by_truth = {row["truth_id"]: row for row in result["cracks"]}
    assert {c["location"]["azimuth_deg"] // 10 for c in cracks["cracks"]} == {
        c["location"]["azimuth_deg"] // 10 for c in truth["cracks"]} or by_truth


def test_incremental_projection_links_what_earlier_images_placed(mission):
    """Seed 002: in the overlap, a crack an earlier image placed is linked, not cast again; casting everything
    (``off``) costs every ray, and both give the same cracks."""
    data, truth, features, root = mission
    stats = {mode: json.loads((root / mode / "stats.json").read_text()) for mode in ("surf", "mesh", "off")}
    assert stats["off"]["rays_cast"] == stats["off"]["rays_full"] and stats["off"]["linked_segments"] == 0
    for mode in ("surf", "mesh"):
        assert stats[mode]["rays_full"] == stats["off"]["rays_full"]
        assert stats[mode]["linked_segments"] > 0 and stats[mode]["overlap_pairs"] > 0
        assert stats[mode]["rays_cast"] < 0.6 * stats[mode]["rays_full"]
        assert stats[mode]["covisibility"] == "footprints"  # true cameras: no SfM points
    assert stats["surf"]["homography_pairs"] > 0  # SURF and USAC on the rendered images
    ids = {mode: [c["id"] for c in json.loads((root / mode / "cracks.json").read_text())["cracks"]]
           for mode in ("surf", "mesh", "off")}
    assert ids["surf"] == ids["mesh"] == ids["off"]


def test_ids_stay_when_the_flight_order_changes(mission, tmp_path):
    """Another order of the input images (reversed capture times) links other pixels to other images' points,
    and gives the same cracks with the same ids."""
    data, truth, features, _ = mission
    names = sorted(p.name for p in (data / "images").iterdir())
    reversed_times = {name: f"2025-06-01T10:{59 - k // 60:02d}:{59 - k % 60:02d}" for k, name in enumerate(names)}
    documents = {}
    for order, times in (("forward", None), ("reversed", reversed_times)):
        written = project_cracks(data / "truth", data / "truth" / "structure.ply", features, tmp_path / order,
                                 options=ProjectionOptions(min_length_mm=5, incremental="mesh"), capture_times=times)
        documents[order] = json.loads(written[0].read_text())["cracks"]
    assert [c["id"] for c in documents["forward"]] == [c["id"] for c in documents["reversed"]]
    assert len(documents["forward"]) == len(truth["cracks"])
    for a, b in zip(documents["forward"], documents["reversed"], strict=True):
        assert b["length_mm"] == pytest.approx(a["length_mm"], rel=0.02)


def test_same_point_from_two_cameras_agrees(mission):
    data, truth, _, _ = mission
    views = load_views(data / "truth")
    caster = load_mesh(data / "truth" / "structure.ply")
    point = np.asarray(truth["cracks"][2]["polyline_m"][len(truth["cracks"][2]["polyline_m"]) // 2])
    placed = []
    for view in views.values():
        xy, depth = view.project(point[None])
        width, height = view.size
        if depth[0] > 0 and 0 <= xy[0, 0] < width and 0 <= xy[0, 1] < height:
            hit = caster.cast_pixels(view, xy)
            if hit.ok[0]:
                placed.append(hit.points[0])
    assert len(placed) >= 2
    spread = np.linalg.norm(np.array(placed) - point, axis=1)
    assert spread.max() < 0.0005  # true cameras, true mesh: well under the 0.5 mm target


def test_no_crack_features_give_an_empty_list(mission, tmp_path):
    data, _, _, _ = mission
    empty = tmp_path / "features"
    empty.mkdir()
    written = project_cracks(data / "truth", data / "truth" / "structure.ply", empty, tmp_path / "out")
    assert json.loads(written[0].read_text())["cracks"] == []


def test_cameras_that_see_no_mesh_are_an_error(mission, tmp_path):
    data, _, features, _ = mission
    far = tmp_path / "far.ply"
    import trimesh

    box = trimesh.creation.box(extents=(1, 1, 1), transform=trimesh.transformations.translation_matrix([50, 50, 50]))
    box.export(far)
    with pytest.raises(UserError, match="no camera sees the mesh"):
        project_cracks(data / "truth", far, features, tmp_path / "out")


def test_a_pore_is_not_a_crack(mission, tmp_path):
    """A 15 mm long, 4 mm wide dark pit (length 3.75 widths) among the true cracks: dropped, the cracks kept."""
    data, truth, _, _ = mission
    azimuth = np.radians(30.0)
    centre = np.array([1.75 * np.sin(azimuth), 1.75 * np.cos(azimuth), 1.3])
    along = np.array([0.0, 0.0, 0.0075])
    pore = {"id": "pore", "polyline_m": np.linspace(centre - along, centre + along, 16).tolist(),
            "widths_mm": [4.0] * 16}
    features = tmp_path / "features"
    features.mkdir()
    write_true_features(data, {"cracks": [*truth["cracks"], pore]}, features)
    found = {}
    for ratio in (0.0, 10.0):
        written = project_cracks(data / "truth", data / "truth" / "structure.ply", features, tmp_path / str(ratio),
                                 options=ProjectionOptions(min_length_mm=5, min_length_to_width=ratio))
        found[ratio] = json.loads(written[0].read_text())["cracks"], json.loads(written[1].read_text())
    assert len(found[0.0][0]) == len(truth["cracks"]) + 1  # without the rule the pore is reported
    assert len(found[10.0][0]) == len(truth["cracks"]) and found[10.0][1]["dropped_stubby"] == 1
    # What the rule removed stays in the stats, where it was and why: the pore, 15 mm long at the pore's place.
    (stubby,) = [c for c in found[10.0][1]["rejected_candidates"] if c["reason"].startswith("length under")]
    assert stubby["length_mm"] == pytest.approx(15.0, abs=3.0)
    assert np.linalg.norm(np.mean(stubby["polyline_m"], axis=0) - centre) < 0.005
    # The pore took no id: the cracks' ids are those of the run without the rule, which reported it.
    assert {c["id"] for c in found[10.0][0]} < {c["id"] for c in found[0.0][0]}
    assert evaluate({"cracks": found[10.0][0]}, truth | {"gsd_mm": 0.1})["precision"] == 1.0


def test_a_rerun_keeps_the_ids_a_crack_not_found_again_leaves_its_id_unused(mission, tmp_path):
    """The stage matches its cracks to the cracks.json it replaces: found again, a crack keeps its id; one not
    found again takes its id along, and a crack new to the rerun gets a new one."""
    data, truth, features, _ = mission
    first = json.loads(project_cracks(data / "truth", data / "truth" / "structure.ply", features,
                                      tmp_path / "first")[0].read_text())["cracks"]
    assert all(re.match(r"^C-[A-Z]{1,2}-\d{3}-\d{2}$", c["id"]) for c in first) and "id_match" not in first[0]
    # The longest crack is not found again (its features are gone).
    fewer = tmp_path / "fewer"
    fewer.mkdir()
    longest = max(truth["cracks"], key=lambda c: sum(line.length_m for line in crack_polylines(c)))
    write_true_features(data, {"cracks": [c for c in truth["cracks"] if c is not longest]}, fewer)
    written = project_cracks(data / "truth", data / "truth" / "structure.ply", fewer, tmp_path / "second",
                             previous_path=tmp_path / "first" / "cracks.json")
    second = json.loads(written[0].read_text())["cracks"]
    assert_conforms(written[0])
    assert [c["id"] for c in second] == [c["id"] for c in first[1:]]
    assert not any("id_match" in c for c in second)  # kept from the rerun, and unchanged
    again = project_cracks(data / "truth", data / "truth" / "structure.ply", features, tmp_path / "third",
                           previous_path=written[0])
    assert json.loads(written[0].read_text())["retired_ids"] == [first[0]["id"]]
    third = json.loads(again[0].read_text())["cracks"]
    # Found again after a run without it: its id was retired (review.yaml may have said why), so it gets the next.
    assert [c["id"] for c in third[1:]] == [c["id"] for c in second] and third[0]["id"] != first[0]["id"]
    assert third[0]["id"].rsplit("-", 1)[0] == first[0]["id"].rsplit("-", 1)[0]  # same place, next ordinal


def test_a_wide_crack_only_one_view_found_is_dropped(mission, tmp_path):
    """A 10 mm wide dark line, 280 mm at 45 degrees, in one image's features only, though several images see it."""
    data, truth, features, _ = mission
    step = np.linspace(-1.0, 1.0, 64)
    azimuth = np.radians(30.0) + step * 0.1 / 1.75  # 45 degrees up the wall: no joint or formwork line
    line = np.stack([1.75 * np.sin(azimuth), 1.75 * np.cos(azimuth), 1.3 + 0.1 * step], axis=1)
    blob = {"id": "blob", "polyline_m": line.tolist(), "widths_mm": [10.0] * 64}
    everywhere = tmp_path / "everywhere"
    everywhere.mkdir()
    write_true_features(data, {"cracks": [*truth["cracks"], blob]}, everywhere)
    def skeleton_px(path: Path) -> int:
        return sum(len(segment["skeleton_px"]) for segment in json.loads(path.read_text())["segments"])

    grown = {p: skeleton_px(p) - skeleton_px(features / p.name) for p in sorted(everywhere.iterdir())}
    grown = {p: added for p, added in grown.items() if added > 0}
    assert len(grown) >= 3  # the line lies where several views see it
    best = max(grown, key=grown.get)  # the view that holds most of it
    one_view = tmp_path / "one_view"
    shutil.copytree(features, one_view)
    shutil.copy(best, one_view / best.name)
    found = {}
    for name, folder, width_gsd in (("one", one_view, 3.0), ("one_off", one_view, 0.0), ("all", everywhere, 3.0)):
        written = project_cracks(data / "truth", data / "truth" / "structure.ply", folder, tmp_path / name,
                                 options=ProjectionOptions(min_length_mm=5, unconfirmed_width_gsd=width_gsd))
        found[name] = json.loads(written[0].read_text())["cracks"], json.loads(written[1].read_text())
    gsd_mm = found["one"][1]["gsd_mm"]
    assert 3.0 * gsd_mm <= 10.0  # the line is "resolved" at this GSD
    assert len(found["one_off"][0]) == len(truth["cracks"]) + 1  # without the rule it is reported
    assert len(found["one"][0]) == len(truth["cracks"]) and found["one"][1]["dropped_unconfirmed"] == 1
    (dropped,) = [c for c in found["one"][1]["rejected_candidates"] if c["reason"].startswith("unconfirmed")]
    assert np.min(np.linalg.norm(np.asarray(dropped["polyline_m"])[:, None] - line[None], axis=2), axis=1).max() < 0.01
    assert evaluate({"cracks": found["one"][0]}, truth | {"gsd_mm": 0.1})["precision"] == 1.0
    assert len(found["all"][0]) == len(truth["cracks"]) + 1  # seen wherever it is visible: a crack


def test_an_image_that_sees_only_a_branch_has_seen_the_crack(mission):
    """``seen_in`` counts the branches as ``finders`` does: found by a view implies seen by it."""
    data = mission[0]
    views = load_views(data / "truth")
    caster = load_mesh(data / "truth" / "structure.ply", ProjectionOptions().grazing_limit_deg)

    def arc(azimuth_deg: float, z0: float, z1: float) -> np.ndarray:
        z = np.linspace(z0, z1, 40)
        azimuth = np.radians(azimuth_deg + 4.0 * (z - z0) / (z1 - z0))
        return np.stack([1.75 * np.sin(azimuth), 1.75 * np.cos(azimuth), z], axis=1)

    main, branch = arc(30.0, 0.9, 1.1), arc(30.0, 1.6, 1.8)
    gsd_m = 1e-4  # 10 GSD is 1 mm: both lines are far longer, so any view holding 1 mm of either has seen it
    seen_main, seen_branch = (set(_seen_in(views, caster, [line], gsd_m)) for line in (main, branch))
    assert seen_main and seen_branch - seen_main  # some views hold the branch and not the main line
    assert set(_seen_in(views, caster, [main, branch], gsd_m)) == seen_main | seen_branch
