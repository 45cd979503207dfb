"""``towerscan plan -o OUT/`` replaces OUT/ whole or not at all, and never takes files of another kind with it."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

import flightplan.plan_stage
from core.errors import UserError
from flightplan.plan_stage import plan_inspection
from tests.fixtures import TOWER


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_replan_that_fails_midway_leaves_the_earlier_plan_whole(tmp_path, monkeypatch):
    out = tmp_path / "plan"
    _, written = plan_inspection(TOWER, out)
    assert {p.parent for p in written} == {out} and (out / "plan.png").is_file() and (out / "mission.kmz").is_file()
    before = contents(out)

    def disk_full(*_args: object) -> Path:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(flightplan.plan_stage, "write_plan_png", disk_full)  # plan.json and missions written first
    with pytest.raises(OSError, match="No space left"):
        plan_inspection(TOWER, out)
    assert contents(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan"]  # no temporary folder left beside it


def test_a_folder_with_other_files_is_refused_untouched(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match=r"mine: holds files that are not a plan's \(notes.txt\)"):
        plan_inspection(TOWER, out)
    assert contents(out) == {"notes.txt": b"mine"}
