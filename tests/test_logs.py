"""Logging: a stage's native-library output goes to its log file, towerscan's own lines to the terminal."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.fixtures import REPO

SCRIPT = '''
import ctypes, os, sys, warnings
from pathlib import Path
from core.logs import configure_console, stage_log
configure_console(verbose=sys.argv[2] == "verbose")
libc = ctypes.CDLL(None)
with stage_log(Path(sys.argv[1]), "sfm") as log:
    log.info("a stage line")
    libc.printf(b"native stdout\\n")    # C stdio, fully buffered into a pipe: flushed by the redirect
    os.write(2, b"native stderr\\n")     # what glog does
    print("a python print")
    warnings.warn("a library warning")
print("after the stage")
'''


def run_stage(tmp_path: Path, mode: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path), mode], capture_output=True, text=True,
                          timeout=60, cwd=REPO)


def test_native_output_goes_to_the_stage_log_not_the_terminal(tmp_path):
    result = run_stage(tmp_path, "quiet")
    assert result.returncode == 0, result.stderr
    assert result.stdout == "a python print\nafter the stage\n"
    assert result.stderr == "INFO: a stage line\n"  # the library's warning is in the log only
    log = (tmp_path / "sfm.log").read_text()
    for line in ("native stdout", "native stderr", "INFO towerscan.sfm: a stage line", "a library warning"):
        assert line in log, line


def test_verbose_leaves_native_output_on_the_terminal(tmp_path):
    result = run_stage(tmp_path, "verbose")
    assert result.returncode == 0, result.stderr
    assert "native stdout" in result.stdout and "native stderr" in result.stderr
    assert "a library warning" in result.stderr
    assert "native" not in (tmp_path / "sfm.log").read_text()
