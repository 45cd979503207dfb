"""The command line: --help for every command, and `towerscan plan` end to end."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cli.main import COMMANDS
from tests.contracts import assert_conforms
from tests.fixtures import SCENES


def towerscan(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def test_help_lists_every_command():
    result = towerscan("--help")
    assert result.returncode == 0
    for name, _, _ in COMMANDS:
        assert name in result.stdout


@pytest.mark.parametrize("name", [name for name, _, _ in COMMANDS])
def test_each_command_has_help(name):
    result = towerscan(name, "--help")
    assert result.returncode == 0
    assert f"towerscan {name}" in result.stdout


def test_unknown_command_is_one_line_exit_2():
    result = towerscan("fly")
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1


def test_plan_writes_every_file_and_prints_summary(tmp_path):
    out = tmp_path / "plan"
    result = towerscan("plan", str(SCENES / "tower_section.yaml"), "-o", str(out))
    assert result.returncode == 0, result.stderr
    for words in ("standoff", "GSD", "footprint", "rotation step", "vertical step", "columns x rows",
                  "flight time", "batteries"):
        assert words in result.stdout
    for name in ("plan.json", "mission.kmz", "mission.plan", "mission.geojson", "plan.png"):
        assert (out / name).stat().st_size > 0, name
    assert list(out.glob("mission*.csv"))
    assert_conforms(out / "plan.json")
    plan = json.loads((out / "plan.json").read_text())
    assert plan["derived"]["images"] == 108
    assert plan["derived"]["gsd_mm"] == pytest.approx(6.17 / 2000 * 700 / 4.5)


def test_plan_from_flags_alone_and_over_a_spec(tmp_path):
    out = tmp_path / "flags"
    result = towerscan("plan", "--type", "cylinder", "--height", "130", "--radius", "1.75", "--camera",
                       "seed002_apsc_85mm", "--standoff", "2", "--overlap", "0.5", "--vertical-overlap", "0.5",
                       "--allow-above-ceiling", "-o", str(out))
    assert result.returncode == 0, result.stderr
    derived = json.loads((out / "plan.json").read_text())["derived"]
    assert (derived["columns"], derived["rows"]) == (40, 710)
    assert not (out / "mission.kmz").exists()  # no reference given: plan.json and plan.png only

    over = tmp_path / "over"
    result = towerscan("plan", str(SCENES / "tower_section.yaml"), "--standoff", "0.9", "-o", str(over))
    assert result.returncode == 0, result.stderr
    assert json.loads((over / "plan.json").read_text())["derived"]["standoff_m"] == 0.9


@pytest.mark.parametrize(("flags", "words"), [
    (["--type", "cylinder", "--height", "30", "--radius", "-1", "--standoff", "2"], "--radius: Input should be"),
    (["--type", "cylinder", "--height", "30", "--radius", "2", "--standoff", "2", "--overlap", "1"], "--overlap"),
    (["--type", "box", "--height", "3", "--depth", "1", "--standoff", "1"], "--width: Field required"),
])
def test_bad_flags_name_the_flag(tmp_path, flags, words):
    result = towerscan("plan", *flags, "-o", str(tmp_path / "x"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"towerscan: error: {words}"] or words in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("value", ["-0.5", "often", "nan"])
def test_a_bad_flip_average_gate_is_one_line_exit_2(tmp_path, value):
    result = towerscan("segment", str(tmp_path), "-o", str(tmp_path / "out"), "--flip-average-above", value)
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert "--flip-average-above" in result.stderr and "'off'" in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def tiny_workspace(tiny_job, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """The tiny job run up to its segmentation by ``towerscan run``, and what the command printed."""
    work = tmp_path_factory.mktemp("cli") / "work"
    return work, towerscan("run", str(tiny_job), "-w", str(work), "--until", "segmentation")


def test_the_terminal_shows_stage_lines_and_the_logs_keep_colmap(tiny_workspace):
    work, result = tiny_workspace
    assert result.returncode == 0, result.stderr[-2000:]
    glog = re.compile(r"^[IWEF]\d{8} [\d:.]+ +\d+ \w+\.cc:\d+\]", re.M)  # COLMAP's glog line prefix
    assert not glog.search(result.stderr + result.stdout)
    assert "INFO: sfm: done in" in result.stderr
    assert len((result.stdout + result.stderr).splitlines()) < 20
    assert len(glog.findall((work / "logs" / "sfm.log").read_text())) > 10


def test_segment_on_a_workspace_honours_its_flags(tiny_workspace, tmp_path):
    """``segment -w`` runs the stage with the flags' options, reruns only when they change or on --overwrite."""
    work = tmp_path / "work"
    shutil.copytree(tiny_workspace[0], work)
    stats_path = work / "segmentation" / "stats.json"
    assert json.loads(stats_path.read_text())["mode"] == "otsu"  # the job's

    def segment(*flags: str) -> dict:
        result = towerscan("segment", "-w", str(work), *flags)
        assert result.returncode == 0, result.stderr[-2000:]
        assert result.stdout.strip() == str(work / "segmentation")
        return json.loads(stats_path.read_text())

    cnn = segment("--mode", "cnn", "--flip-average-above", "off")
    assert cnn["mode"] == "cnn" and cnn["config"]["flip_average_above"] is None
    written = stats_path.stat().st_ino  # each run writes stats.json anew (atomically: a new file)
    assert segment() == cnn  # the workspace's job now holds those options: up to date, not rerun
    assert stats_path.stat().st_ino == written
    # Rerun on request. Its timings told it apart before, until two runs took the same 1.552 s.
    assert segment("--overwrite")["mode"] == "cnn" and stats_path.stat().st_ino != written
    assert segment("--mode", "otsu")["mode"] == "otsu"
    result = towerscan("segment", str(work), "-w", str(work))
    assert result.returncode == 2 and "not both" in result.stderr
