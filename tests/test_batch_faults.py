"""Faults in a batch: transient errors retried with back-off, a full disk told in one line that names the stage.

The stages are two small ones registered for the test (``frames`` counts its input files' characters, ``sfm``
writes a file per count and fails as its options say), run in this process: by the batch's retry loop
(:class:`workflows.batch.BatchRun`) around the Ray executor's stage body (:func:`workflows.ray_executor.run_stage`,
which maps a stage's error to its exit code as a Ray worker does), and by ``towerscan run``; both read
their exit codes and lines from the one table, :func:`core.errors.exit_status`.
"""

from __future__ import annotations

import errno
import json
import logging
import os
from pathlib import Path
from typing import Literal

import pytest
from pydantic import BaseModel, ConfigDict

import pipeline.chain  # noqa: F401  (registers the real stages now: run_stage's import of it then adds none below)
from cli.main import main
from core.errors import EXIT_USAGE
from core.workspace import Workspace
from pipeline import stages
from pipeline.stages import Stage, StageContext
from workflows.batch import run_batch
from workflows.ray_executor import run_stage


class CountOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FlakyOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fail: Literal["never", "transient", "crash", "disk_full"] = "never"
    failures: int = 2
    """How many calls fail before one succeeds (``transient`` only)."""


CALLS: list[str] = []


def count_stage(ctx: StageContext) -> list[Path]:
    """Count the characters of each input file."""
    CALLS.append("frames")
    counts = {p.name: len(p.read_text()) for d in ctx.job.inputs.image_dirs() for p in sorted(d.iterdir())}
    out = ctx.out_dir / "counts.json"
    out.write_text(json.dumps(counts))
    return [out]


def flaky_stage(ctx: StageContext) -> list[Path]:
    """Write one file per count, failing as ``ctx.options.fail`` says: a disk full on the second file."""
    CALLS.append("sfm")
    options = ctx.options
    if options.fail == "transient" and CALLS.count("sfm") <= options.failures:
        raise TimeoutError("the shared filesystem did not answer")
    if options.fail == "crash":
        raise ValueError("a bug")
    written = []
    for index, (name, count) in enumerate(sorted(json.loads((ctx.upstream("frames") / "counts.json").read_text())
                                                 .items())):
        path = ctx.out_dir / f"{name}.sum"
        if options.fail == "disk_full" and index == 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        path.write_text(str(count * 2))
        written.append(path)
    return written


@pytest.fixture
def chain(monkeypatch):
    monkeypatch.setattr(stages, "_REGISTRY", {})
    stages.register(Stage("frames", CountOptions, count_stage))
    stages.register(Stage("sfm", FlakyOptions, flaky_stage, reads_inputs=False))
    CALLS.clear()


def make_job(folder: Path, sfm_options: str = "") -> Path:
    images = folder / "images"
    images.mkdir(parents=True, exist_ok=True)
    for name, text in [("a.txt", "aaa"), ("b.txt", "bbbbb")]:
        if not (images / name).exists():  # written again, they would be new inputs to the frames stage
            (images / name).write_text(text)
    job = folder / "tower.yaml"
    options = f"stages:\n  sfm: {sfm_options}\n" if sfm_options else ""
    job.write_text(f"inputs:\n  images: images\n{options}")
    return job


def stage_files(workspace: Path) -> dict[str, dict[str, bytes]]:
    """Each stage folder's files and their bytes."""
    return {stage: {p.name: p.read_bytes() for p in (workspace / stage).iterdir()} for stage in ("frames", "sfm")}


def in_process(job_path: Path, workspace: Path) -> tuple[int, str]:
    """A :data:`workflows.batch.RunJob` that runs the job here, as a Ray stage task does, so the test's stages run."""
    return run_stage(str(job_path), str(workspace), "sfm")


def test_transient_failures_are_retried_with_backoff(tmp_path, chain, caplog):
    job = make_job(tmp_path, "{fail: transient, failures: 2}")
    with caplog.at_level(logging.WARNING, logger="workflows.batch"):
        [result] = run_batch([job], tmp_path / "batch", retries=2, backoff_s=0.01, run_job=in_process)
    assert (result.state, result.attempts, result.error) == ("done", 3, None)
    assert CALLS == ["frames", "sfm", "sfm", "sfm"]  # each retry resumed after the finished frames stage
    delays = [record.getMessage().rsplit("retrying in ", 1)[1] for record in caplog.records
              if record.name == "workflows.batch"]
    assert delays == ["0.01 s", "0.02 s"]  # exponential back-off
    assert result.wall_s >= 0.03
    assert (tmp_path / "batch" / "tower" / "sfm" / "b.txt.sum").read_text() == "10"


def test_a_crash_is_not_retried(tmp_path, chain):
    [result] = run_batch([make_job(tmp_path, "{fail: crash}")], tmp_path / "batch", retries=2, backoff_s=0.01,
                         run_job=in_process)
    assert (result.state, result.attempts, result.last_stage) == ("failed", 1, "sfm")
    assert result.error == "towerscan: stage sfm failed: ValueError: a bug (details in the workspace's logs/)"


def test_a_full_disk_names_the_stage_and_the_file_and_keeps_earlier_stages(tmp_path, chain, capsys):
    job = make_job(tmp_path)
    workspace = tmp_path / "work"
    assert main(["run", str(job), "-w", str(workspace)]) == 0
    manifest = json.loads(Workspace(workspace).manifest_path.read_text())
    outputs_before = stage_files(workspace)
    capsys.readouterr()

    make_job(tmp_path, "{fail: disk_full}")
    assert main(["run", str(job), "-w", str(workspace)]) == EXIT_USAGE
    err = capsys.readouterr().err
    [line] = [line for line in err.splitlines() if line.startswith("towerscan:")]
    # The traceback is in the stage's log (and on the terminal with --verbose).
    assert "Traceback" not in err and "Traceback" in (Workspace(workspace).logs_dir / "sfm.log").read_text()
    stage_dir, file_name = Path(line.rsplit(" ", 1)[1]).parent, "b.txt.sum"
    assert line == f"towerscan: stage sfm failed: disk full writing {stage_dir / file_name}"
    assert stage_dir.parent == workspace and stage_dir.name.startswith(".sfm.")  # the stage's temporary folder
    after = json.loads(Workspace(workspace).manifest_path.read_text())
    assert after["stages"]["frames"] == manifest["stages"]["frames"]
    assert after["stages"]["sfm"]["state"] == "failed" and "No space left" in after["stages"]["sfm"]["error"]
    assert stage_files(workspace) == outputs_before  # the earlier outputs whole, sfm's previous one too
    assert not [p for p in workspace.iterdir() if p.name.startswith(".")]  # no temporary folder left
    assert CALLS == ["frames", "sfm", "sfm"]

    # The batch reads the same table: the same line, and a full disk is not transient, so it is not retried.
    [result] = run_batch([job], tmp_path / "batch", retries=2, backoff_s=0.01, run_job=in_process)
    assert (result.state, result.attempts, result.last_stage) == ("failed", 1, "sfm")
    assert result.error.startswith("towerscan: stage sfm failed: disk full writing ")
    assert result.error.endswith(file_name)
