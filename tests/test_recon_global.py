"""Global mapping is selectable and its model is validated (FINDINGS.md: GLOMAP once mis-posed an image)."""

from __future__ import annotations

import numpy as np

from reconstruction.mapping import CameraPrior, SfmOptions, validate_model
from reconstruction.sfm import run_sfm
from tests.test_recon_synth import CAMERA, grid_views, write_views


def test_global_mapping_runs_and_a_bad_focal_length_is_caught(tmp_path):
    views = grid_views([10, 20, 30], [1.3, 1.7], seed=6)
    paths = write_views(tmp_path / "images", views, gps_sigma_m=None)
    names = [p.name for p in paths]
    prior = CameraPrior(320, 240, CAMERA.fx_px, CAMERA.fy_px, calibrated=True)
    cameras = dict.fromkeys(names, prior)
    result = run_sfm(tmp_path / "images", names, cameras, tmp_path / "work", options=SfmOptions(mapper="global"))
    assert len(result.registered) == 6
    # Either the global model passed validation, or it was replaced by an incremental one and said so.
    assert result.mapper == "global" or result.notes[0].startswith("global mapping rejected")
    model = result.reconstruction
    assert validate_model(model, cameras) == []
    camera = next(iter(model.cameras.values()))
    camera.params = np.array([-camera.params[0], *camera.params[1:]])  # GLOMAP's failure: a negative focal
    assert any("focal length" in problem for problem in validate_model(model, cameras))
