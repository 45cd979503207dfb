"""Dense depth, fusion and the mesh on the simulated tower section, against the true surface (issue 5).

Half the mission (the first three columns of stops, 18 images) at 320 x 240 px (GSD ~3 mm),
the simulator's TRUE cameras with sparse points triangulated on them, run through the
``dense`` and ``mesh`` stage functions of a real workspace. Error bands in GSD as issue 5
states them; the full-size figures come from tests/benchmarks/bench_dense.py.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np
import open3d as o3d
import pycolmap
import pytest
import torch
from pydantic import BaseModel

from core.workspace import Workspace
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from pipeline.chain import STAGES
from pipeline.job import JobSpec
from pipeline.stages import Stage, StageContext
from reconstruction.dense.consistency import PosedDepth
from reconstruction.dense.mapio import read_map
from reconstruction.dense.sparse import triangulate_known_poses
from reconstruction.dense.workspace import DenseWorkspace
from reconstruction.dense_stage import DenseOptions, MeshOptions
from reconstruction.mapping import model_gsd_m
from reconstruction.mesh.compare import distance_to, round_region, sample, surface_agreement
from simulator.simulate import simulate
from tests.contracts import assert_conforms
from tests.fixtures import TOWER

SPEC = load_inspection_spec(TOWER)
SCALE = 0.16
GSD_M = 0.00048 * 2000 / round(2000 * SCALE)


def simulated_views(out: Path, stops: Iterable[int], scale: float = SCALE) -> tuple[Path, pycolmap.Reconstruction]:
    """Simulate the given stops (waypoint ids, one shot each); return the data folder and the true
    cameras with sparse points triangulated on them."""
    plan = make_plan(SPEC)
    keep = set(stops)
    plan = replace(plan, waypoints=[replace(wp, shots=1) for wp in plan.waypoints if wp.id in keep])
    data = simulate(write_plan(plan, out / "plan.json"), TOWER, out / "data", scale=scale)
    model = triangulate_known_poses(pycolmap.Reconstruction(data / "truth"), data / "images", out / "sparse")
    return data, model


def stage_workspace(root: Path, model: pycolmap.Reconstruction, images: Path) -> tuple[Workspace, JobSpec]:
    """A job workspace whose ``frames`` and ``sfm`` outputs are the given images and model."""
    workspace = Workspace(root).create()
    shutil.copytree(images, workspace.stage_dir("frames") / "images")
    (workspace.stage_dir("sfm") / "model").mkdir(parents=True)
    model.write_binary(workspace.stage_dir("sfm") / "model")
    # What the sfm stage records of the model that the dense and mesh stages read: its measured GSD.
    (workspace.stage_dir("sfm") / "stats.json").write_text(json.dumps({"gsd_mm": 1000.0 * model_gsd_m(model)}))
    job = JobSpec.model_validate({"name": "tower", "structure": SPEC.structure.model_dump(),
                                  "inputs": {"images": str(images)}})
    return workspace, job


def run_stage(stage: Stage, workspace: Workspace, job: JobSpec, options: BaseModel) -> list[Path]:
    """Run one stage function straight into its workspace folder (the runner's temporary folder is not needed)."""
    out = workspace.stage_dir(stage.name)
    out.mkdir(parents=True, exist_ok=True)
    return stage.run(StageContext(job, options, workspace, out, logging.getLogger("test")))


@pytest.fixture(scope="module")
def tower(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("dense_tower")
    data, model = simulated_views(root, range(1, 19))
    workspace, job = stage_workspace(root / "work", model, data / "images")
    run_stage(STAGES["dense"], workspace, job, DenseOptions(downscale=1.0, num_threads=1))
    run_stage(STAGES["mesh"], workspace, job, MeshOptions())
    return {"data": data, "model": model, "work": workspace}


def _true_depth(posed: PosedDepth, truth: o3d.geometry.TriangleMesh) -> np.ndarray:
    """Camera z of the true surface through each depth-map pixel (the map's own (col, row) rays)."""
    rays = posed.pixel_rays().numpy()
    centre = -posed.R.T @ posed.t
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth))
    query = np.hstack([np.tile(centre, (rays.shape[1], 1)), (posed.R.T @ rays).T]).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(query))["t_hit"].numpy().reshape(posed.depth.shape)


def test_depth_maps_match_the_true_surface(tower: dict) -> None:
    dense = DenseWorkspace(tower["work"].stage_dir("dense") / "workspace")
    model = dense.model()
    truth = o3d.io.read_triangle_mesh(str(tower["data"] / "truth" / "structure.ply"))
    errors, valid = [], []
    for image in list(model.images.values())[::6]:
        depth = read_map(dense.depth_path(image.name))
        normal = read_map(dense.normal_path(image.name))
        pose = image.cam_from_world()
        posed = PosedDepth(torch.from_numpy(depth), model.cameras[image.camera_id].calibration_matrix(),
                           pose.rotation.matrix(), np.asarray(pose.translation))
        truth_depth = _true_depth(posed, truth)
        ok = depth > 0
        errors.append(np.abs(depth[ok] - truth_depth[ok]))
        valid.append(ok.mean())
        # Normals face the camera: their camera-frame z is negative on a surface seen from the front.
        assert np.median(normal[ok][:, 2]) < -0.9
    errors = np.concatenate(errors)
    assert np.median(errors) < 0.5 * GSD_M
    assert np.percentile(errors, 95) < 2.0 * GSD_M
    assert min(valid) > 0.3


def test_mesh_meets_the_issue_bands_against_the_true_surface(tower: dict) -> None:
    mesh = o3d.io.read_triangle_mesh(str(tower["work"].stage_dir("mesh") / "mesh.ply"))
    truth = o3d.io.read_triangle_mesh(str(tower["data"] / "truth" / "structure.ply"))
    # The region these 18 stops inspect: the first three columns (azimuth 0-24 deg) over the spec's heights.
    agreement = surface_agreement(mesh, truth, tower["model"], 3 * GSD_M,
                                  region=lambda p: round_region(p, (0.0, 24.0), SPEC.region.height_m))
    assert agreement["median_m"] <= 1.5 * GSD_M
    assert agreement["p95_m"] <= 4.0 * GSD_M
    assert agreement["completeness"] >= 0.95
    assert mesh.has_vertex_colors()


def test_primitive_fit_and_mesh_stats(tower: dict) -> None:
    mesh_dir = tower["work"].stage_dir("mesh")
    assert_conforms(mesh_dir / "stats.json")
    stats = json.loads((mesh_dir / "stats.json").read_text())
    assert stats["method"] == "poisson" and stats["dense_points"] > 10_000
    radius = stats["fit"]["params"]["base_radius_m"]
    assert abs(radius - SPEC.structure.base_radius_m) / SPEC.structure.base_radius_m < 0.005
    assert stats["primitive_distance_m"]["median"] < 1.5 * GSD_M
    assert stats["coverage"]["completeness"] > 0.9
    primitive = o3d.io.read_triangle_mesh(str(mesh_dir / "primitive.ply"))
    assert primitive.is_watertight()
    on_truth, _ = sample(o3d.io.read_triangle_mesh(str(tower["data"] / "truth" / "structure.ply")), 20_000)
    lateral = on_truth[(on_truth[:, 2] > 0.9) & (on_truth[:, 2] < 2.1)]
    assert np.median(distance_to(primitive, lateral)) < 0.005 * radius
    for key in ("poisson", "primitive", "compare", "total"):
        assert key in stats["timings_s"]


def test_dense_folder_has_no_litter(tower: dict) -> None:
    # COLMAP's fusion writes a visibility file beside its cloud; the stage removes it.
    dense_dir = tower["work"].stage_dir("dense")
    assert [p.name for p in dense_dir.iterdir() if p.name.endswith(".vis")] == []
