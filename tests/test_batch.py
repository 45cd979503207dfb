"""`towerscan batch`: three jobs, one with a corrupt image folder; the batch goes on and says why."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from core.errors import UserError
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from simulator.simulate import simulate
from tests.contracts import assert_conforms
from tests.fixtures import STRUCTURE, TOWER
from workflows.batch import load_batch


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("batch")
    plan = make_plan(load_inspection_spec(TOWER))
    plan = replace(plan, waypoints=[replace(wp, shots=min(wp.shots, 1)) for wp in plan.waypoints])
    return simulate(write_plan(plan, root / "plan.json"), TOWER, root / "data", scale=0.2)


def write_job(folder: Path, name: str, images: Path, log: Path | None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    job = folder / f"{name}.yaml"
    log_line = f"  flight_log: {log}\n" if log else ""
    job.write_text(f"{STRUCTURE}\ninputs:\n  images: {images}\n{log_line}")
    return job


def test_batch_with_a_corrupt_folder(flight, tmp_path):
    jobs_dir = tmp_path / "jobs"
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    for index in range(5):
        (corrupt / f"{index:04d}_1.jpg").write_bytes(b"\xff\xd8 not really a jpeg " * 10)
    copy = tmp_path / "copy"
    shutil.copytree(flight / "images", copy)
    jobs = [write_job(jobs_dir, "tower_a", flight / "images", flight / "flight_log.csv"),
            write_job(jobs_dir, "tower_b", copy, flight / "flight_log.csv"),
            write_job(jobs_dir, "broken", corrupt, None)]
    batch = tmp_path / "batch"
    result = subprocess.run([sys.executable, "-m", "cli", "batch", *map(str, jobs), "-w", str(batch),
                             "--max-parallel", "2"], capture_output=True, text=True, timeout=1800)
    assert result.returncode == 1, result.stderr  # one job failed
    assert_conforms(batch / "summary.json")
    summary = {row["job"]: row for row in json.loads((batch / "summary.json").read_text())["jobs"]}
    assert summary["tower_a"]["state"] == summary["tower_b"]["state"] == "done"
    assert summary["broken"]["state"] == "failed"
    assert "corrupt" in summary["broken"]["error"] or "usable" in summary["broken"]["error"]
    assert "broken" in result.stderr  # the log names the failed job
    share = max(1, (os.cpu_count() or 1) // 2)  # two jobs side by side share the cores (core.threads)
    for name in ("tower_a", "tower_b"):
        manifest = json.loads((batch / name / "manifest.json").read_text())
        assert all(record["state"] == "done" for record in manifest["stages"].values())
        sfm_log = (batch / name / "logs" / "sfm.log").read_text()
        assert f"sfm: started ({share} CPU threads, the batch's share)" in sfm_log
    # The two good jobs processed the same images (multi-threaded COLMAP is not bit-reproducible, so
    # each is held to the registration target rather than to the other).
    for name in ("tower_a", "tower_b"):
        assert json.loads((batch / name / "sfm" / "stats.json").read_text())["registered"] >= 34


def test_duplicate_job_names_are_refused(tmp_path, flight):
    first = write_job(tmp_path / "one", "tower", flight / "images", None)
    second = write_job(tmp_path / "two", "tower", flight / "images", None)
    with pytest.raises(UserError, match="job names must be unique"):
        load_batch([first, second])
