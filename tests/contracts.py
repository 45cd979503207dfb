"""Validate our JSON outputs with the shared contract checker (../shared/contracts/check.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.fixtures import contract_checker


def assert_conforms(*paths: Path) -> None:
    """Run the contract checker on ``paths``; fail with its report when any file does not conform."""
    result = subprocess.run([sys.executable, str(contract_checker()), *map(str, paths)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
