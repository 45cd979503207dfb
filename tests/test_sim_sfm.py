"""COLMAP can reconstruct the simulated tower mission: the concrete has texture SfM can match."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pycolmap

from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from simulator.simulate import simulate
from tests.fixtures import TOWER


def test_pycolmap_registers_the_tower_section_mission(tmp_path: Path) -> None:
    # The whole planned route (36 stops), one shot per stop, at a quarter of the camera's
    # resolution (500 x 375 px, ~1.9 mm/px): small enough for CI, the same geometry as flown.
    plan = make_plan(load_inspection_spec(TOWER))
    plan = replace(plan, waypoints=[replace(wp, shots=min(wp.shots, 1)) for wp in plan.waypoints])
    data = simulate(write_plan(plan, tmp_path / "plan.json"), TOWER, tmp_path / "data", scale=0.25)
    images = sorted(p.name for p in (data / "images").iterdir())
    assert len(images) == 36

    database = tmp_path / "database.db"
    options = pycolmap.FeatureExtractionOptions(num_threads=2)
    pycolmap.extract_features(database, data / "images", camera_mode=pycolmap.CameraMode.SINGLE,
                              extraction_options=options, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(database, matching_options=pycolmap.FeatureMatchingOptions(num_threads=2),
                              device=pycolmap.Device.cpu)
    (tmp_path / "sparse").mkdir()
    mapping = pycolmap.IncrementalPipelineOptions(num_threads=2, random_seed=0, extract_colors=False)
    models = pycolmap.incremental_mapping(database, data / "images", tmp_path / "sparse", options=mapping)
    assert models, "no model"
    best = max(models.values(), key=lambda rec: rec.num_reg_images())
    assert best.num_reg_images() / len(images) >= 0.95
    assert best.compute_mean_reprojection_error() < 1.0
