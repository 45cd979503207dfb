"""The random-scene benchmark's machinery: ablations rerun only what they change, and scores summarise."""

from __future__ import annotations

import json

import pytest

from core.workspace import Workspace
from pipeline.chain import run_job_file
from tests.fixtures import TOWER
from workflows.random_bench import PreparedScene, run_ablation, summarise


def test_summary_takes_the_median_and_the_worst_in_the_right_direction() -> None:
    rows = [{"recall": 1.0, "length_rel_err_mean": 0.01}, {"recall": 0.5, "length_rel_err_mean": 0.2},
            {"recall": 0.9, "length_rel_err_mean": None}]
    summary = summarise(rows)
    assert summary["recall"] == {"median": 0.9, "worst": 0.5, "scenes": 3}
    assert summary["length_rel_err_mean"] == {"median": pytest.approx(0.105), "worst": 0.2, "scenes": 2}
    assert summary["precision"]["scenes"] == 0


def test_an_ablation_reruns_projection_on_the_baseline_and_leaves_the_baseline_alone(tiny_job, tmp_path) -> None:
    batch = tmp_path / "batch"
    run_job_file(tiny_job, batch / "tiny")
    baseline = Workspace(batch / "tiny")
    before = {p: p.read_bytes() for p in baseline.root.rglob("*.json")}
    scene = PreparedScene(seed=0, name="tiny", scene_path=TOWER, data_dir=tiny_job.parent / "data",
                          job_path=tiny_job, crack_kinds={})
    rows = run_ablation([scene], batch, "no 3-D joint filter", {"projection": {"joint_filter": False}}, tmp_path)
    assert {p: p.read_bytes() for p in baseline.root.rglob("*.json")} == before
    ablated = json.loads((tmp_path / "ablations" / "no-3-D-joint-filter" / "tiny" / "manifest.json").read_text())
    original = json.loads(baseline.manifest_path.read_text())
    for stage in ("frames", "sfm", "mesh", "segmentation"):  # up to date by their hashes: not run again
        assert ablated["stages"][stage]["finished"] == original["stages"][stage]["finished"]
    assert ablated["stages"]["projection"]["input_hash"] != original["stages"]["projection"]["input_hash"]
    assert "report" not in ablated["stages"] and original["stages"]["report"]["state"] == "done"
    assert len(rows) == 1 and rows[0]["recall"] is not None and rows[0]["seed"] == 0
    # The code as it is, from segmentation on: segmentation runs again, the reconstruction does not.
    rerun = run_ablation([scene], batch, "this code", {}, tmp_path, rerun_from="segmentation")
    again = json.loads((tmp_path / "ablations" / "this-code" / "tiny" / "manifest.json").read_text())
    assert again["stages"]["sfm"]["finished"] == original["stages"]["sfm"]["finished"]
    assert again["stages"]["segmentation"]["finished"] != original["stages"]["segmentation"]["finished"]
    assert rerun[0]["recall"] == pytest.approx(rows[0]["recall"])
