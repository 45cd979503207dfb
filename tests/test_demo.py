"""`towerscan demo` end to end on the packaged scene (small images, in a temporary folder)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.contracts import assert_conforms


def test_demo_runs_every_existing_step(tmp_path):
    work = tmp_path / "demo"
    result = subprocess.run([sys.executable, "-m", "cli", "demo", "-w", str(work), "--scale", "0.2"],
                            capture_output=True, text=True, timeout=1800)
    assert result.returncode == 0, result.stderr
    plan = json.loads((work / "plan" / "plan.json").read_text())
    assert plan["derived"]["images"] == 108
    assert len(list((work / "data" / "images").glob("*.jpg"))) == 108
    assert_conforms(work / "plan" / "plan.json", work / "data" / "ground_truth.json")
    assert (work / "job.yaml").exists() and (work / "manifest.json").exists()
    manifest = json.loads((work / "manifest.json").read_text())
    assert [name for name, record in manifest["stages"].items() if record["state"] == "done"] == [
        "frames", "sfm", "dense", "mesh", "segmentation", "projection", "report"]
    assert_conforms(work / "sfm" / "stats.json", work / "mesh" / "stats.json", work / "projection" / "cracks.json",
                    work / "evaluation.json")
    for name in ("report.pdf", "model.glb", "cracks.csv"):
        assert (work / "report" / name).stat().st_size > 0
    evaluation = json.loads((work / "evaluation.json").read_text())
    assert evaluation["mesh_error_mm"]["median"] < 2.4  # under one GSD at this scale (2.4 mm/px)
    assert "time per step" in result.stdout and "accuracy against truth" in result.stdout
