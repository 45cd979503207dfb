"""Resume verifies what the stages wrote: a damaged output reruns its stage, a changed upstream output the
stages after it, an unchanged workspace is left alone; the report reruns on its own for its own inputs."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
from pathlib import Path

import pytest
import yaml
from pydantic import BaseModel, ConfigDict

from core.workspace import Workspace
from pipeline import stages
from pipeline.chain import STAGES
from pipeline.job import load_job
from pipeline.runner import run_job
from pipeline.stages import Stage, StageContext
from tests.test_report_workspace import make_workspace


class ToyOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tag: str = "x"


RUNS: list[str] = []
STAMPS: dict[str, str] = {}
"""What each toy stage writes into its stats.json: a real stage's stats hold its timings, new on every run."""


def toy_stage(name: str, upstream: str | None) -> Stage:
    """A stage that writes ``model/out.bin`` (its input's content and its tag) and ``stats.json``."""

    def run(ctx: StageContext) -> list[Path]:
        RUNS.append(name)
        if upstream is None:
            source = ",".join(sorted(p.name for d in ctx.job.inputs.image_dirs() for p in d.iterdir()))
        else:
            source = (ctx.upstream(upstream) / "model" / "out.bin").read_text()
        (ctx.out_dir / "model").mkdir()
        out = ctx.out_dir / "model" / "out.bin"
        out.write_text(f"{source}|{name}:{ctx.options.tag}")
        stats = ctx.out_dir / "stats.json"
        stats.write_text(json.dumps({"stamp": STAMPS.get(name, "")}))
        return [out, stats]

    return Stage(name, ToyOptions, run, reads_inputs=upstream is None)


@pytest.fixture
def toy_chain(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(stages, "_REGISTRY", {})
    for name, upstream in (("frames", None), ("sfm", "frames"), ("dense", "sfm")):
        stages.register(toy_stage(name, upstream))
    RUNS.clear()
    STAMPS.clear()


@pytest.fixture
def job_path(tmp_path: Path) -> Path:
    images = tmp_path / "images"
    images.mkdir()
    for name in ("a.jpg", "b.jpg"):
        (images / name).write_bytes(name.encode())
    job = tmp_path / "tower.yaml"
    job.write_text(f"inputs:\n  images: {images}\n")
    return job


def file_states(root: Path) -> dict[str, tuple[int, int]]:
    """(inode, mtime_ns) of every file under ``root``: a rewrite, even of the same bytes, changes them."""
    return {str(p.relative_to(root)): (p.stat().st_ino, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


def reruns(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "towerscan.runner" and r.getMessage().endswith("rerun")]


def test_an_unchanged_workspace_is_skipped_and_not_rewritten(toy_chain, job_path, tmp_path, caplog):
    ws = Workspace(tmp_path / "work")
    manifest = run_job(load_job(job_path), ws)
    record = manifest["stages"]["sfm"]
    assert {"state", "input_hash", "outputs", "started", "finished", "error"} <= set(record)  # the contract's keys
    assert sorted(record["output_files"]) == record["outputs"] == ["sfm/model/out.bin", "sfm/stats.json"]
    out = ws.root / "sfm" / "model" / "out.bin"
    assert record["output_files"]["sfm/model/out.bin"] == {
        "sha256": hashlib.sha256(out.read_bytes()).hexdigest(), "size": out.stat().st_size,
        "mtime_ns": out.stat().st_mtime_ns}
    before = {stage: file_states(ws.stage_dir(stage)) for stage in ("frames", "sfm", "dense")}
    with caplog.at_level(logging.INFO, logger="towerscan.runner"):
        run_job(load_job(job_path), ws)
    assert RUNS == ["frames", "sfm", "dense"]
    assert {stage: file_states(ws.stage_dir(stage)) for stage in before} == before
    assert [r.getMessage() for r in caplog.records if "up to date" in r.getMessage()] == [
        "frames: up to date, skipped", "sfm: up to date, skipped", "dense: up to date, skipped"]


@pytest.mark.parametrize(("damage", "words"), [
    ("truncate", "output model/out.bin changed since it was written"),
    ("delete", "output model/out.bin is missing"),
    ("edit", "output model/out.bin changed since it was written"),  # the same size: found by its hash
])
def test_a_damaged_output_reruns_its_stage_and_the_ones_after(toy_chain, job_path, tmp_path, caplog, damage, words):
    ws = Workspace(tmp_path / "work")
    run_job(load_job(job_path), ws)
    out = ws.root / "sfm" / "model" / "out.bin"
    if damage == "truncate":
        out.write_bytes(out.read_bytes()[:3])
    elif damage == "delete":
        out.unlink()
    else:
        out.write_bytes(out.read_bytes().upper())
    STAMPS["sfm"] = "second run"
    with caplog.at_level(logging.INFO, logger="towerscan.runner"):
        run_job(load_job(job_path), ws)
    assert RUNS == ["frames", "sfm", "dense", "sfm", "dense"]
    assert reruns(caplog) == [f"sfm: {words}: rerun", "dense: the output of sfm changed: rerun"]
    assert out.read_text() == "a.jpg,b.jpg|frames:x|sfm:x"


@pytest.mark.parametrize("rebuilt", ["different", "identical"])
def test_a_rebuilt_upstream_output_reruns_what_reads_it_only_when_it_differs(toy_chain, job_path, tmp_path, caplog,
                                                                             rebuilt):
    ws = Workspace(tmp_path / "work")
    run_job(load_job(job_path), ws)
    (ws.root / "frames" / "stats.json").unlink()
    if rebuilt == "different":
        STAMPS["frames"] = "second run"
    before = file_states(ws.stage_dir("dense"))
    with caplog.at_level(logging.INFO, logger="towerscan.runner"):
        run_job(load_job(job_path), ws)
    if rebuilt == "different":
        assert RUNS[3:] == ["frames", "sfm", "dense"]
        assert reruns(caplog) == ["frames: output stats.json is missing: rerun",
                                  "sfm: the output of frames changed: rerun",
                                  "dense: the output of frames changed: rerun"]
    else:  # the same bytes again: what reads them is up to date
        assert RUNS[3:] == ["frames"]
        assert file_states(ws.stage_dir("dense")) == before


def test_a_copy_that_kept_no_times_is_checked_by_content_once(toy_chain, job_path, tmp_path):
    run_job(load_job(job_path), Workspace(tmp_path / "work"))
    shutil.copytree(tmp_path / "work", tmp_path / "copy", copy_function=shutil.copy, symlinks=True)  # new mtimes
    ws = Workspace(tmp_path / "copy")
    run_job(load_job(job_path), ws)
    assert RUNS == ["frames", "sfm", "dense"]
    out = ws.root / "sfm" / "model" / "out.bin"
    manifest = json.loads(ws.manifest_path.read_text())
    assert manifest["stages"]["sfm"]["output_files"]["sfm/model/out.bin"]["mtime_ns"] == out.stat().st_mtime_ns


def toy_report(ctx: StageContext) -> list[Path]:
    RUNS.append("report")
    out = ctx.out_dir / "report.txt"
    out.write_text("report")
    return [out]


def test_the_report_reruns_alone_for_its_job_section_review_plan_and_previous(toy_chain, job_path, tmp_path, caplog):
    stages.register(dataclasses.replace(STAGES["report"], run=toy_report, needs=()))  # what the report hashes
    ws = Workspace(tmp_path / "work")
    previous = tmp_path / "previous.json"
    previous.write_text("{}")
    job_path.write_text(job_path.read_text() + f"report: {{site: Noord, previous: {previous}}}\n")
    run_job(load_job(job_path), ws)
    assert RUNS == ["frames", "sfm", "dense", "report"]

    def changed(change) -> list[str]:
        caplog.clear()
        RUNS.clear()
        change()
        with caplog.at_level(logging.INFO, logger="towerscan.runner"):
            run_job(load_job(job_path), ws)
        assert RUNS == ["report"]
        return reruns(caplog)

    assert changed(lambda: ws.review_yaml.write_text("accepted: [C0001]\n")) == ["report: review.yaml changed: rerun"]
    assert changed(lambda: ws.review_yaml.unlink()) == ["report: review.yaml changed: rerun"]
    assert changed(lambda: previous.write_text('{"cracks": []}')) == ["report: previous.json changed: rerun"]
    assert changed(lambda: (ws.root / "plan.json").write_text("{}")) == ["report: plan.json changed: rerun"]
    assert changed(lambda: job_path.write_text(job_path.read_text().replace("Noord", "Zuid"))) == [
        "report: its options or inputs changed: rerun"]


def test_a_new_review_reruns_the_real_report(tmp_path, monkeypatch, caplog):
    work = make_workspace(tmp_path, images=1, mesh=False, plan=False)
    monkeypatch.setattr(stages, "_REGISTRY", {})
    stages.register(dataclasses.replace(STAGES["report"], needs=()))  # projection's outputs are in the workspace
    run_job(load_job(work / "job.yaml"), Workspace(work))
    pdf = work / "report" / "report.pdf"
    first = pdf.stat().st_ino
    run_job(load_job(work / "job.yaml"), Workspace(work))
    assert pdf.stat().st_ino == first  # up to date: not written again
    crack = json.loads((work / "projection" / "cracks.json").read_text())["cracks"][0]["id"]
    (work / "review.yaml").write_text(yaml.safe_dump({"rejected": {crack: "formwork edge"}}))
    with caplog.at_level(logging.INFO, logger="towerscan.runner"):
        run_job(load_job(work / "job.yaml"), Workspace(work))
    assert reruns(caplog) == ["report: review.yaml changed: rerun"]
    assert pdf.stat().st_ino != first
    assert crack not in (work / "report" / "cracks.csv").read_text()
