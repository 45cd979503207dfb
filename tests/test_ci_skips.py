"""The CI rule of tests/conftest.py, on a tiny suite run in a subprocess: only a missing GPU may skip."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.fixtures import REPO

PROBE = '''
import pytest

def test_needs_a_tool():
    pytest.skip("pdftoppm (poppler-utils) is not installed")

def test_needs_a_gpu():
    pytest.skip("no CUDA GPU on this machine")

def test_runs():
    assert True
'''


def run_probe(tmp_path: Path, ci: bool) -> subprocess.CompletedProcess:
    (tmp_path / "conftest.py").write_text((REPO / "tests" / "conftest.py").read_text())
    (tmp_path / "test_probe.py").write_text(PROBE)
    env = {**os.environ, "CI": "true" if ci else "", "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", str(tmp_path)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)


def test_in_ci_a_skip_for_anything_but_a_gpu_fails(tmp_path):
    result = run_probe(tmp_path, ci=True)
    assert result.returncode == 1, result.stdout
    assert "1 failed, 1 passed, 1 skipped" in result.stdout
    assert "skipped in CI, where only a missing GPU may skip a test: pdftoppm" in result.stdout


def test_outside_ci_skips_stay_skips(tmp_path):
    result = run_probe(tmp_path, ci=False)
    assert result.returncode == 0, result.stdout
    assert "1 passed, 2 skipped" in result.stdout
