"""SIGKILL `towerscan run` at random moments, rerun each time: nothing half-written, the same final outputs.

A tiny job (12 simulated images at scale 0.2; the Otsu segmentation and no depth maps,
``dense: {enabled: false}``, so that the CNN's and the torch sweep's CPU time, tens of
seconds a run, do not crowd out the kills; single-threaded COLMAP, which makes every
stage repeatable) runs through every stage of the chain, once uninterrupted as the
reference. A
second workspace is then killed N times at seeded random moments, each rerun resuming
it; once it has finished, further kills hit ``--rerun-from`` a random stage, so the
replacement of a finished folder is killed too. After every kill the workspace is
checked: the manifest parses, every output a ``done`` stage lists exists, a present
stage folder holds exactly the reference's files, and what a killed writer left behind
is at most the one thing it was writing (the runner removes the rest when it starts).
Finally the resumed run's outputs are the reference's (:mod:`tests.outputs`: the same
``cracks.json`` numbers and report files).
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict

from core.atomic import remove_stale_temps
from core.errors import UserError
from core.workspace import Workspace
from pipeline import stages
from pipeline.job import load_job
from pipeline.runner import run_job, workspace_lock
from pipeline.stages import Stage, StageContext
from tests.fixtures import STRUCTURE
from tests.outputs import assert_same_results, files

KILLS = 10


def cli(*args: str) -> list[str]:
    """The command line of ``towerscan ARGS``."""
    return [sys.executable, "-m", "cli", *args]


def start(job: Path, work: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(cli("run", str(job), "-w", str(work), *extra),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def manifest_of(work: Path) -> dict:
    path = work / "manifest.json"
    return json.loads(path.read_text()) if path.exists() else {"stages": {}}


def check_not_half_written(work: Path, reference: dict[str, list[str]]) -> list[str]:
    """Assert the state a kill left; return the names of the leftovers of the write it interrupted."""
    if not work.exists():  # killed before the runner made the workspace
        return []
    manifest = manifest_of(work)  # parses: it is written atomically
    for stage, record in manifest["stages"].items():
        if record["state"] == "done":
            missing = [rel for rel in record["outputs"] if not (work / rel).exists()]
            assert not missing, f"{stage} is done but lacks {missing[:3]}"
    for stage, names in reference.items():
        if (work / stage).exists():
            assert files(work / stage) == names, f"{stage}/ is present but not complete"
    leftovers = sorted(p.name for p in work.iterdir() if p.name.startswith(".") and p.name != ".")
    temp_dirs = [name for name in leftovers if name.endswith(".tmp") and (work / name).is_dir()]
    temp_files = [name for name in leftovers if name.endswith(".tmp") and not (work / name).is_dir()]
    old = [name for name in leftovers if name.endswith(".old")]
    # One stage folder being written, one file being replaced, one folder being swapped: the rerun removed the rest.
    assert len(temp_dirs) <= 1 and len(temp_files) <= 1 and len(old) <= 1, leftovers
    assert set(leftovers) == set(temp_dirs) | set(temp_files) | set(old), leftovers
    return leftovers


def test_sigkill_at_random_moments_then_resume(tiny_job, tmp_path):
    ref = tmp_path / "ref"
    begin = time.perf_counter()
    result = subprocess.run(cli("run", str(tiny_job), "-w", str(ref)), capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - begin
    assert result.returncode == 0, result.stderr[-2000:]
    ref_manifest = manifest_of(ref)
    names = list(ref_manifest["stages"])
    assert {"frames", "sfm", "segmentation"} <= set(names)
    durations = {name: record["duration_s"] for name, record in ref_manifest["stages"].items()}
    startup = max(0.5, wall - sum(durations.values()))  # interpreter and imports: the same in every run
    reference = {name: files(ref / name) for name in names}

    rng = random.Random(20261214)
    work = tmp_path / "run"  # as long a path as the reference's: the report prints it (tests.outputs)
    kills, finished_runs, leftovers_seen = 0, 0, 0
    for _ in range(4 * KILLS):
        if kills == KILLS:
            break
        records = manifest_of(work)["stages"]
        todo = [name for name in names if records.get(name, {}).get("state") != "done"]
        extra: tuple[str, ...] = ()
        if not todo:  # finished already: kill a rerun, which replaces finished folders
            stage = rng.choice(names)
            extra, todo = ("--rerun-from", stage), names[names.index(stage):]
        # A moment in the run's lifetime, mostly after the imports, where the writing happens.
        delay = rng.uniform(0.6 * startup, startup + sum(durations[name] for name in todo))
        process = start(tiny_job, work, *extra)
        try:
            process.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGKILL)
            process.wait()
        _, err = process.communicate()
        if process.returncode == -signal.SIGKILL:
            kills += 1
        else:
            assert process.returncode == 0, err.decode()[-2000:]
            finished_runs += 1
        leftovers_seen += len(check_not_half_written(work, reference))
    assert kills == KILLS

    final = subprocess.run(cli("run", str(tiny_job), "-w", str(work)), capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr[-2000:]
    assert check_not_half_written(work, reference) == []  # nothing left behind by any of the kills
    assert not list(work.glob("*.partial"))  # the stages' partial areas go once the stages have finished
    manifest = manifest_of(work)
    assert list(manifest["stages"]) == names
    assert all(record["state"] == "done" for record in manifest["stages"].values())
    assert_same_results(work, ref, names)
    print(f"{kills} kills, {finished_runs} runs that finished first, {leftovers_seen} leftovers cleaned")


# --- the runner's part: stale temporaries are removed under the workspace lock -----------------------


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _copy_stage(ctx: StageContext) -> list[Path]:
    out = ctx.out_dir / "names.txt"
    out.write_text("\n".join(sorted(p.name for d in ctx.job.inputs.image_dirs() for p in d.iterdir())))
    return [out]


@pytest.fixture
def one_stage_job(tmp_path, monkeypatch) -> Path:
    monkeypatch.setattr(stages, "_REGISTRY", {})
    stages.register(Stage("frames", _Options, _copy_stage))
    images = tmp_path / "images"
    images.mkdir()
    (images / "a.jpg").write_bytes(b"x")
    job = tmp_path / "job.yaml"
    job.write_text(f"{STRUCTURE}\ninputs:\n  images: {images}\n")
    return job


def test_runner_removes_what_a_killed_run_left(one_stage_job, tmp_path):
    ws = Workspace(tmp_path / "ws")
    run_job(load_job(one_stage_job), ws)
    # What SIGKILL leaves: a stage's temporary folder, a manifest's temporary file, a swap's old folder.
    (ws.root / ".frames.k1ll3d__.tmp").mkdir()
    (ws.root / ".frames.k1ll3d__.tmp" / "half.txt").write_text("half")
    (ws.root / ".manifest.json.abcd1234.tmp").write_text("{")
    (ws.root / ".frames.old").mkdir()
    (ws.root / "notes.tmp").write_text("not ours: not hidden")
    manifest = run_job(load_job(one_stage_job), ws)
    assert manifest["stages"]["frames"]["state"] == "done"
    assert sorted(p.name for p in ws.root.iterdir() if p.name.startswith(".")) == []
    assert (ws.root / "notes.tmp").exists()
    assert (ws.stage_dir("frames") / "names.txt").read_text() == "a.jpg"
    assert remove_stale_temps(ws.root) == []


def test_a_second_run_of_a_workspace_is_refused(one_stage_job, tmp_path):
    ws = Workspace(tmp_path / "ws")
    with workspace_lock(ws), pytest.raises(UserError, match="another towerscan run"):
        run_job(load_job(one_stage_job), ws)
    run_job(load_job(one_stage_job), ws)  # the lock is released again
