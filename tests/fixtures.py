"""What the tests read: the example scenes in the repository, the shared contract checks, a job's structure.

The example scenes are the packaged ones (``workflows/scenes/``, the same files as the
workplace's ``shared/scenes``). Only the JSON Schemas and ``check.py`` of
``../shared/contracts`` live outside the repository: a test that needs them skips, saying so,
where a checkout has no ``../shared`` beside it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "workflows" / "scenes"
TOWER = SCENES / "tower_section.yaml"
PIER = SCENES / "pier_face.yaml"
CONTRACTS = REPO.parent / "shared" / "contracts"
STRUCTURE = ("structure: {type: cylinder, base_radius_m: 1.75, height_m: 3.0, "
             "reference: {lat: 32.99, lon: 112.53, alt_m: 150.0}}")
"""The structure line of the job YAMLs the tests write (the example tower section's 3 m)."""


def contract_checker() -> Path:
    """``../shared/contracts/check.py``; skips the calling test where the checkout has no ``../shared``."""
    checker = CONTRACTS / "check.py"
    if not checker.is_file():
        pytest.skip(f"the shared contract checks are absent ({checker}): clone beside ../shared to run them")
    return checker
