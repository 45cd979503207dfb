"""Clear messages and the primitive fallback: textureless and blurred views, no valid depth, an empty mesh."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pycolmap
import pytest

from core.errors import UserError
from reconstruction.dense_stage import DenseOptions, MeshOptions, run_dense, run_mesh
from reconstruction.mapping import model_gsd_m
from tests.contracts import assert_conforms
from tests.test_dense_tower import SPEC, simulated_views

LOG = logging.getLogger("test")


@pytest.fixture(scope="module")
def views(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, pycolmap.Reconstruction]:
    """Nine stops (three columns of three) at 320 x 240 px, true cameras with triangulated points."""
    root = tmp_path_factory.mktemp("dense_failures")
    data, model = simulated_views(root, [2, 3, 4, 9, 10, 11, 14, 15, 16])
    return data / "images", model


def _spoiled(images: Path, out: Path, flat: list[str] = (), blurred: list[str] = ()) -> Path:
    """A copy of ``images`` with some images made uniform grey and some heavily blurred."""
    shutil.copytree(images, out)
    for name in flat:
        image = cv2.imread(str(out / name))
        cv2.imwrite(str(out / name), np.full_like(image, 128))
    for name in blurred:
        cv2.imwrite(str(out / name), cv2.GaussianBlur(cv2.imread(str(out / name)), (0, 0), 2.5))
    return out


def test_textureless_and_blurred_views_are_named(views: tuple[Path, pycolmap.Reconstruction], tmp_path: Path) -> None:
    images, model = views
    names = sorted(img.name for img in model.images.values())
    spoiled = _spoiled(images, tmp_path / "images", flat=[names[4]], blurred=[names[1]])
    stats = run_dense(model, spoiled, tmp_path, DenseOptions(downscale=1.0, num_threads=1), LOG, model_gsd_m(model))
    messages = "\n".join(stats["messages"])
    assert f"{names[4]}: no valid depth: textureless" in messages
    assert f"{names[1]}: depth for only" in messages and "blurred" in messages
    by_name = {v["image"]: v for v in stats["views"]}
    assert by_name[names[4]]["valid"] == 0.0 and by_name[names[0]]["valid"] > 0.3
    assert stats["maps_written"] == len(names) - 1 and stats["points"] > 5000


def test_no_valid_depth_anywhere_falls_back_to_the_primitive(views: tuple[Path, pycolmap.Reconstruction],
                                                              tmp_path: Path) -> None:
    images, model = views
    names = [img.name for img in model.images.values()]
    dense = run_dense(model, _spoiled(images, tmp_path / "images", flat=names), tmp_path / "dense",
                      DenseOptions(downscale=1.0, num_threads=1), LOG, model_gsd_m(model))
    assert dense["points"] == 0 and "no view gave a valid depth map" in dense["messages"][-1]
    with pytest.raises(UserError, match="no dense points to mesh.*method: primitive"):
        run_mesh(tmp_path / "dense", model, SPEC.structure, tmp_path / "poisson", MeshOptions(method="poisson"),
                 LOG, model_gsd_m(model))
    with pytest.raises(UserError, match="no structure to fit"):
        run_mesh(tmp_path / "dense", model, None, tmp_path / "none", MeshOptions(), LOG, model_gsd_m(model))
    stats = run_mesh(tmp_path / "dense", model, SPEC.structure, tmp_path / "mesh", MeshOptions(),
                     LOG, model_gsd_m(model))
    assert stats["method"] == "primitive" and stats["fit"]["points"] == "sparse"
    assert "meshing the fitted structure instead" in stats["messages"][0]
    assert abs(stats["fit"]["params"]["base_radius_m"] / SPEC.structure.base_radius_m - 1) < 0.02
    assert_conforms(tmp_path / "mesh" / "stats.json")


def test_an_empty_poisson_mesh_falls_back_to_the_primitive(views: tuple[Path, pycolmap.Reconstruction],
                                                             tmp_path: Path) -> None:
    """A cloud whose normals were lost gives Poisson nothing to integrate: an empty mesh, named, then the fit."""
    images, model = views
    dense = tmp_path / "dense"
    stats = run_dense(model, images, dense, DenseOptions(num_threads=1), LOG, model_gsd_m(model))
    cloud = o3d.io.read_point_cloud(str(dense / "fused.ply"))
    cloud.normals = o3d.utility.Vector3dVector(np.zeros((len(cloud.points), 3)))
    o3d.io.write_point_cloud(str(dense / "fused.ply"), cloud)
    (dense / "stats.json").write_text(json.dumps({**stats, "points": 6000}))  # over min_points either way
    result = run_mesh(dense, model, SPEC.structure, tmp_path / "mesh", MeshOptions(), LOG, model_gsd_m(model))
    assert result["method"] == "primitive" and "Poisson mesh is empty" in result["messages"][0]
    assert_conforms(tmp_path / "mesh" / "stats.json")
    with pytest.raises(UserError, match="empty after trimming"):
        run_mesh(dense, model, SPEC.structure, tmp_path / "strict", MeshOptions(method="poisson"),
                 LOG, model_gsd_m(model))


def test_dense_disabled_is_the_fast_primitive_mode(views: tuple[Path, pycolmap.Reconstruction],
                                                   tmp_path: Path) -> None:
    images, model = views
    dense = run_dense(model, images, tmp_path / "dense", DenseOptions(enabled=False), LOG, model_gsd_m(model))
    assert dense["points"] == 0 and not (tmp_path / "dense" / "workspace").exists()
    stats = run_mesh(tmp_path / "dense", model, SPEC.structure, tmp_path / "mesh", MeshOptions(),
                     LOG, model_gsd_m(model))
    assert stats["method"] == "primitive" and stats["triangles"] > 1000
