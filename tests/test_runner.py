"""The stage runner: skip when up to date, rerun on change or on request, no half-written output."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict

from core.errors import UserError
from core.workspace import Workspace
from pipeline import stages
from pipeline.job import load_job
from pipeline.runner import StageFailed, run_job
from pipeline.stages import Stage, StageContext


class CountOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    suffix: str = ".txt"


class SumOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fail_after_files: int | None = None


RUNS: list[str] = []


def count_stage(ctx: StageContext) -> list[Path]:
    """Count the characters of each input file with the suffix: a real, checkable computation."""
    RUNS.append("frames")
    counts = {p.name: len(p.read_text()) for d in ctx.job.inputs.image_dirs() for p in sorted(d.iterdir())
              if p.suffix == ctx.options.suffix}
    out = ctx.out_dir / "counts.json"
    out.write_text(json.dumps(counts))
    return [out]


def sum_stage(ctx: StageContext) -> list[Path]:
    RUNS.append("sfm")
    counts = json.loads((ctx.upstream("frames") / "counts.json").read_text())
    written = []
    for index, (name, count) in enumerate(sorted(counts.items())):
        if ctx.options.fail_after_files is not None and index == ctx.options.fail_after_files:
            raise RuntimeError("simulated crash in the middle of the stage")
        path = ctx.out_dir / f"{name}.sum"
        path.write_text(str(count * 2))
        written.append(path)
    return written


@pytest.fixture
def chain(monkeypatch):
    monkeypatch.setattr(stages, "_REGISTRY", {})
    stages.register(Stage("frames", CountOptions, count_stage))
    stages.register(Stage("sfm", SumOptions, sum_stage, reads_inputs=False))
    RUNS.clear()


def make_job(tmp_path: Path, options: str = "") -> Path:
    images = tmp_path / "images"
    images.mkdir(exist_ok=True)
    for name, text in [("a.txt", "aaa"), ("b.txt", "bbbbb"), ("c.dat", "c")]:
        (images / name).write_text(text)
    job = tmp_path / "tower.yaml"
    job.write_text(f"inputs:\n  images: images\n{options}")
    return job


def test_runs_then_skips_then_reruns_from(tmp_path, chain):
    job = load_job(make_job(tmp_path))
    ws = Workspace(tmp_path / "work")
    manifest = run_job(job, ws)
    assert RUNS == ["frames", "sfm"]
    assert json.loads((ws.stage_dir("frames") / "counts.json").read_text()) == {"a.txt": 3, "b.txt": 5}
    assert (ws.stage_dir("sfm") / "b.txt.sum").read_text() == "10"
    assert manifest["stages"]["sfm"]["state"] == "done"
    assert manifest["stages"]["sfm"]["outputs"] == ["sfm/a.txt.sum", "sfm/b.txt.sum"]
    assert (ws.logs_dir / "frames.log").exists()
    assert job.name == "tower" and (ws.root / "job.yaml").exists()

    run_job(job, ws)
    assert RUNS == ["frames", "sfm"]  # nothing changed: both skipped

    run_job(job, ws, rerun_from="sfm")
    assert RUNS == ["frames", "sfm", "sfm"]


def test_changed_input_or_options_rerun_affected_stages(tmp_path, chain):
    job_path = make_job(tmp_path)
    ws = Workspace(tmp_path / "work")
    run_job(load_job(job_path), ws)
    (tmp_path / "images" / "d.txt").write_text("dd")
    run_job(load_job(job_path), ws)
    assert RUNS == ["frames", "sfm", "frames", "sfm"]
    assert (ws.stage_dir("sfm") / "d.txt.sum").read_text() == "4"

    job_path.write_text(job_path.read_text() + "stages:\n  frames: {suffix: .dat}\n")
    run_job(load_job(job_path), ws)
    assert RUNS[-2:] == ["frames", "sfm"]
    assert sorted(p.name for p in ws.stage_dir("sfm").iterdir()) == ["c.dat.sum"]


def test_crash_keeps_previous_output_whole(tmp_path, chain):
    job_path = make_job(tmp_path)
    ws = Workspace(tmp_path / "work")
    run_job(load_job(job_path), ws)
    before = sorted(p.name for p in ws.stage_dir("sfm").iterdir())
    job_path.write_text(job_path.read_text() + "stages:\n  sfm: {fail_after_files: 1}\n")
    with pytest.raises(StageFailed, match="simulated crash"):
        run_job(load_job(job_path), ws)
    assert sorted(p.name for p in ws.stage_dir("sfm").iterdir()) == before
    assert not [p for p in ws.root.iterdir() if p.name.startswith(".")]  # no temporary folder left
    manifest = json.loads(ws.manifest_path.read_text())
    assert manifest["stages"]["sfm"]["state"] == "failed"
    assert "simulated crash" in manifest["stages"]["sfm"]["error"]
    assert manifest["stages"]["frames"]["state"] == "done"


def test_until_stops_early(tmp_path, chain):
    run_job(load_job(make_job(tmp_path)), Workspace(tmp_path / "work"), until="frames")
    assert RUNS == ["frames"]


def test_bad_stage_names_and_options_are_user_errors(tmp_path, chain):
    job = load_job(make_job(tmp_path))
    ws = Workspace(tmp_path / "work")
    with pytest.raises(UserError, match="--rerun-from fly: unknown stage"):
        run_job(job, ws, rerun_from="fly")
    with pytest.raises(UserError, match="--until dense: this stage is not available"):
        run_job(job, ws, until="dense")
    bad = load_job(make_job(tmp_path, "stages:\n  frames: {sufix: .txt}\n"))
    with pytest.raises(UserError, match=r"stages\.frames\.sufix"):
        run_job(bad, ws)


def test_job_yaml_errors_name_file_and_line(tmp_path):
    job = tmp_path / "job.yaml"
    job.write_text("inputs:\n  images: nowhere\n")
    with pytest.raises(UserError, match=r"job\.yaml:2: inputs\.images: Value error, nowhere does not exist"):
        load_job(job)
    job.write_text("inputs:\n  images: .\nstages:\n  fly: {}\n")
    with pytest.raises(UserError, match=r"job\.yaml:4: stages\.fly|job\.yaml:3: stages"):
        load_job(job)


def test_stage_is_absent_until_the_stages_it_needs_exist(monkeypatch):
    monkeypatch.setattr(stages, "_REGISTRY", {})
    stages.register(Stage("report", CountOptions, count_stage, needs=("projection",)))
    stages.register(Stage("frames", CountOptions, count_stage))
    assert [s.name for s in stages.chain()] == ["frames"]
    stages.register(Stage("projection", SumOptions, sum_stage, needs=("frames",)))
    assert [s.name for s in stages.chain()] == ["frames", "projection", "report"]
