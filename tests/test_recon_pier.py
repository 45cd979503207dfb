"""A box pier flown round a corner: both faces end up in one ENU model, where they are.

The simulated pier of ``shared/scenes/pier_face.yaml``, three rows at 0.4 of the
camera's resolution (800 x 600 px). The mapper does not link the faces across the corner
here (at full size it links the south face to the first corner column and the east face
to the second, not across the 30 degrees between them), so the stage georegisters the
second model on its own and joins it. Checked against the simulator's true cameras:
measured 0.3-1.8 cm (median 0.8 cm) and at most 0.35 degrees off.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import yaml

from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from pipeline.commands import reconstruct
from reconstruction.stage import _refined_apart
from simulator.joint_masks import read_truth_cameras
from simulator.simulate import simulate
from tests.contracts import assert_conforms

SCENE = {
    "structure": {"type": "box", "width_m": 2.0, "depth_m": 1.2, "height_m": 4.0,
                  "reference": {"lat": 47.37, "lon": 8.54, "alt_m": 410.0}},
    "camera": {"sensor_width_mm": 6.17, "sensor_height_mm": 4.63, "width_px": 2000, "height_px": 1500,
               "focal_mm": 4.5},
    # Corner columns every 30 degrees, not the default 15: the faces stay two models, so the join is tested.
    "mission": {"standoff_m": 0.8, "overlap": 0.6, "vertical_overlap": 0.6, "scheme": "vertical", "burst": 1,
                "corner_step_deg": 30.0},
    "region": {"faces": ["south", "east"], "height_m": [1.2, 1.8]},
    "surface": {"seed": 11, "albedo": 0.6, "stains": 2},
}


@pytest.fixture(scope="module")
def pier(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pier")
    scene = root / "scene.yaml"
    scene.write_text(yaml.safe_dump(SCENE, sort_keys=False))
    spec = load_inspection_spec(scene)
    simulate(write_plan(make_plan(spec), root / "plan.json"), scene, root / "data", scale=0.4)
    reconstruct(root / "data" / "images", root / "work", structure=spec.structure.model_dump(),
                camera=spec.camera.model_dump(), flight_log=root / "data" / "flight_log.csv",
                stages={"sfm": {"num_threads": 2}}, until="sfm")
    return root


def test_both_faces_are_registered_in_one_enu_model(pier):
    stats = json.loads((pier / "work" / "sfm" / "stats.json").read_text())
    assert_conforms(pier / "work" / "sfm" / "stats.json")
    images = len(list((pier / "data" / "images").iterdir()))
    assert stats["registered"] >= 0.8 * images  # 31 of 36: the south face's edge column and a corner column miss
    assert stats["frame"] == "ENU" and stats["georegistration"]["method"] == "gps+structure"
    # Whether the mapper links the corner or the stage joins a second model, every face is in.
    assert stats["models"] == 1 or any(model["joined"] for model in stats["joined_models"])


def test_the_cameras_of_both_faces_are_where_they_flew(pier):
    """GPS of the simulated flight log: 2 cm per axis; the design faces fix each model's depth and turn."""
    model = pycolmap.Reconstruction(pier / "work" / "sfm" / "model")
    found = {img.name: img.projection_center() for img in model.images.values() if img.has_pose}
    _, truth = read_truth_cameras(pier / "data" / "truth")
    errors = {name: float(np.linalg.norm(found[name] - pose.centre)) for name, pose in truth if name in found}
    faces = {"south": [n for n, p in truth if p.centre[1] < -1.3 and p.centre[0] < 0.9],
             "east": [n for n, p in truth if p.centre[0] > 1.7]}
    for face, names in faces.items():
        assert names and all(name in found for name in names), face
    assert np.median(list(errors.values())) < 0.03 and max(errors.values()) < 0.08
    # Each camera looks at its face square on, as flown: the turn error of the joined model stays small.
    for name, pose in truth:
        if name in found:
            axis = model.find_image_with_name(name).cam_from_world().rotation.matrix()[2]
            assert np.degrees(np.arccos(np.clip(axis @ pose.rotation[2], -1, 1))) < 1.0, name


def test_a_model_whose_camera_was_refined_apart_is_not_joined():
    """Both models share the database's camera id: its images would take the other model's focal length."""
    kept = pycolmap.synthesize_dataset(pycolmap.SyntheticDatasetOptions(
        num_rigs=1, num_cameras_per_rig=1, num_frames_per_rig=4, num_points3D=20))
    other = pycolmap.Reconstruction(kept)
    assert _refined_apart(kept, other) is None
    camera = other.cameras[1]
    params = np.array(camera.params)
    params[0] *= 1.01  # the focal length, refined 1 % apart
    camera.params = params
    assert _refined_apart(kept, other) == 1
