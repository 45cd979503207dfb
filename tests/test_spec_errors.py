"""Bad inspection specs: one line naming the file, the line and the field; exit code 2 on the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from core.errors import UserError
from flightplan.spec import load_inspection_spec

GOOD = """\
structure:
  type: cylinder
  base_radius_m: 1.75
  height_m: 3.0
  reference: {lat: 32.99, lon: 112.53, alt_m: 150.0}
camera: {sensor_width_mm: 6.17, sensor_height_mm: 4.63, width_px: 2000, height_px: 1500, focal_mm: 4.5}
mission:
  standoff_m: 0.7
  overlap: 0.6
region:
  azimuth_deg: [0, 60]
  height_m: [0.9, 2.1]
"""

BAD = [
    # (replace this, with this, expected line number, expected words)
    ("base_radius_m: 1.75", "base_radius_m: -1.75", 3, "structure.base_radius_m: Input should be greater than 0"),
    ("height_m: 3.0", "height_m: 0", 4, "structure.height_m: Input should be greater than 0"),
    ("overlap: 0.6", "overlap: 1.0", 9, "mission.overlap: Input should be less than 1"),
    (", focal_mm: 4.5}", "}", 6, "camera.focal_mm: missing field"),
    ("standoff_m: 0.7", "standof_m: 0.7", 8, "mission.standof_m: unknown key"),
    ("type: cylinder", "type: cylindre", 2, "structure"),
    ("camera: {sensor", "camera: nikon\nx: {sensor", 6, "camera: Value error, unknown camera preset 'nikon'"),
]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


def test_good_spec_loads(tmp_path):
    spec = load_inspection_spec(write(tmp_path, GOOD))
    assert spec.camera_model().focal_mm == 4.5


@pytest.mark.parametrize(("old", "new", "line", "words"), BAD)
def test_bad_spec_names_file_line_and_field(tmp_path, old, new, line, words):
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(UserError) as caught:
        load_inspection_spec(path)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"{path}:{line}: ") or (line is None and message.startswith(str(path)))
    assert words in message


def test_invalid_yaml_is_one_line(tmp_path):
    path = write(tmp_path, GOOD.replace("overlap: 0.6", "overlap: [0.6"))
    with pytest.raises(UserError, match=r"spec\.yaml:\d+: invalid YAML"):
        load_inspection_spec(path)


def _towerscan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(("old", "new", "words"), [
    ("base_radius_m: 1.75", "base_radius_m: -1", "structure.base_radius_m"),
    ("overlap: 0.6", "overlap: 1.5", "mission.overlap"),
    ("standoff_m: 0.7", "standoff_m: 0.2", "under the safe minimum"),
    (", focal_mm: 4.5}", "}", "camera.focal_mm: missing field"),
    ("overlap: 0.6", "overlpa: 0.6", "mission.overlpa: unknown key"),
])
def test_plan_cli_bad_input_exits_2_with_one_line(tmp_path, old, new, words):
    path = write(tmp_path, GOOD.replace(old, new, 1))
    out = tmp_path / "out"
    result = _towerscan("plan", str(path), "-o", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(path) in lines[0] and words in lines[0]
    assert not (out / "plan.json").exists()
