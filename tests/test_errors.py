"""The one exit-code table (core.errors.exit_status) that the CLI and the batch executors share."""

from __future__ import annotations

import errno

import pytest

from core.errors import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TRANSIENT,
    EXIT_USAGE,
    StageFailed,
    UserError,
    WorkerLost,
    exit_status,
    is_transient,
)
from core.workspace import STAGE_NAMES, StageName, Workspace


def _stage_failed(cause: BaseException) -> StageFailed:
    try:
        raise StageFailed("dense", f"{type(cause).__name__}: {cause}") from cause
    except StageFailed as err:
        return err


@pytest.mark.parametrize(("error", "code", "line"), [
    (UserError("job.yaml: line 3: stages.sfm.bogus: unknown key"), EXIT_USAGE,
     "towerscan: error: job.yaml: line 3: stages.sfm.bogus: unknown key"),
    (KeyboardInterrupt(), EXIT_INTERRUPTED, "towerscan: interrupted; rerun the same command to resume"),
    (_stage_failed(OSError(errno.ENOSPC, "No space left on device", "/w/dense/x.bin")), EXIT_USAGE,
     "towerscan: stage dense failed: disk full writing /w/dense/x.bin"),
    (_stage_failed(TimeoutError("worker lost")), EXIT_TRANSIENT,
     "towerscan: stage dense failed: TimeoutError: worker lost (details in the workspace's logs/)"),
    (_stage_failed(ValueError("bad")), EXIT_FAILED,
     "towerscan: stage dense failed: ValueError: bad (details in the workspace's logs/)"),
    (OSError(errno.ENOSPC, "No space left on device", "/w/plan.json"), EXIT_USAGE,
     "towerscan: error: disk full writing /w/plan.json"),
    (ConnectionError("head node gone"), EXIT_TRANSIENT, "towerscan: error: head node gone"),
    (_stage_failed(WorkerLost("node died")), EXIT_TRANSIENT,
     "towerscan: stage dense failed: WorkerLost: node died (details in the workspace's logs/)"),
    (PermissionError(errno.EACCES, "Permission denied"), EXIT_FAILED, "towerscan: error: [Errno 13] Permission denied"),
])
def test_every_error_has_one_code_and_one_line(error, code, line):
    assert exit_status(error) == (code, line)


def test_transient_codes_are_retried():
    assert is_transient(EXIT_TRANSIENT) and is_transient(-9)  # -9: the child was killed (SIGKILL); the rerun resumes
    assert not any(is_transient(code) for code in (EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED))


def test_the_workspace_names_its_stages_and_files(tmp_path):
    ws = Workspace(tmp_path)
    assert [str(name) for name in STAGE_NAMES] == ["frames", "sfm", "dense", "mesh", "segmentation", "projection",
                                                   "report"]
    assert ws.stage(StageName.SFM).stats == tmp_path / "sfm" / "stats.json"
    assert ws.stage(StageName.SFM).read_stats() == {}  # not written yet
    (tmp_path / "sfm").mkdir()
    ws.stage(StageName.SFM).stats.write_text('{"gsd_mm": 0.48}')
    assert ws.stage("sfm").read_stats() == {"gsd_mm": 0.48}
    assert ws.cracks_json == tmp_path / "projection" / "cracks.json"
    assert ws.review_yaml == tmp_path / "review.yaml"
