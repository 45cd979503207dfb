"""The random-scene benchmark's machinery: ablations rerun only what they change, and scores summarise."""

from __future__ import annotations

import json

import pytest

from core.workspace import Workspace
from pipeline.chain import run_job_file
from tests.fixtures import TOWER
from workflows.random_bench import PreparedScene, pooled_crack_figures, run_ablation, summarise, width_error_by_band


def test_summary_takes_the_median_and_the_worst_in_the_right_direction() -> None:
    rows = [{"recall": 1.0, "length_rel_err_mean": 0.01}, {"recall": 0.5, "length_rel_err_mean": 0.2},
            {"recall": 0.9, "length_rel_err_mean": None}]
    summary = summarise(rows)
    assert summary["recall"] == {"median": 0.9, "worst": 0.5, "scenes": 3}
    assert summary["length_rel_err_mean"] == {"median": pytest.approx(0.105), "worst": 0.2, "scenes": 2}
    assert summary["precision"]["scenes"] == 0


def test_pooled_crack_figures_count_every_scenes_cracks_against_issue_19s_bounds() -> None:
    def crack(true_max, err_max, err_mean, true_class, rated, below=False, flag_right=True):
        return {"gsd_mm": 1.0, "truth_gsd_mm": 1.0, "true_max_mm": true_max, "max_width_rel_err": err_max,
                "mean_width_rel_err": err_mean, "true_class": true_class, "rated_class": rated,
                "below_resolution": below, "below_resolution_right": flag_right}
    rows = [{"crack_widths": [crack(1.0, 0.1, 0.1, 3, 3), crack(0.5, -0.3, 0.2, 2, 2)]},
            {"crack_widths": [crack(0.1, 2.0, 1.5, 1, 2, below=True), crack(2.0, 0.6, 0.05, 3, 3, flag_right=False)]},
            {"crack_widths": None}]
    pooled = pooled_crack_figures(rows)
    assert pooled["cracks_found"] == 4 and pooled["cracks_width_scored"] == 3  # 0.1 mm is under 0.3 GSD
    assert pooled["max_within_20pct"] == pytest.approx(1 / 3) and pooled["mean_within_15pct"] == pytest.approx(2 / 3)
    assert pooled["over_1_5x"] == 2  # the unscored hairline counts too
    assert pooled["class_right"] == pytest.approx(0.75) and pooled["class_above_unresolved"] == 1
    assert pooled["below_resolution_right"] == pytest.approx(0.75)
    for row in rows[:2]:
        for c in row["crack_widths"]:
            c["detected_max_mm"] = c["true_max_mm"] * (1.0 + c["max_width_rel_err"])
    bands = width_error_by_band(rows)  # by the measured max in px: 0.3, 0.35, 1.1, 3.2
    assert [b["cracks"] for b in bands] == [2, 0, 1, 1]
    assert bands[0]["sigma"] == pytest.approx(1.4826 * 1.15) and bands[1]["sigma"] is None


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
