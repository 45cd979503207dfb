"""model.glb: reloads with trimesh (one node per crack, named by id) and passes the Khronos glTF Validator.

The validator is the npm package ``gltf-validator``, run with Node. The test looks for it in
``$GLTF_VALIDATOR_PREFIX/node_modules/gltf-validator`` (the prefix ``npm install --prefix``
was given), else in ``tools/node_modules/gltf-validator`` at the repository root (CI:
``npm install --prefix tools gltf-validator``); it is skipped, saying so, when Node or the
package is missing.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.commands import report_workspace
from tests.test_report_workspace import make_workspace

ROOT = Path(__file__).resolve().parents[1]
_VALIDATE_JS = """
const validator = require(process.argv[1]);
const bytes = new Uint8Array(require('fs').readFileSync(process.argv[2]));
validator.validateBytes(bytes).then(r => console.log(JSON.stringify(r.issues)))
  .catch(e => { console.error(String(e)); process.exit(1); });
"""


def _validator() -> Path | None:
    prefix = os.environ.get("GLTF_VALIDATOR_PREFIX")
    candidates = ([Path(prefix) / "node_modules" / "gltf-validator"] if prefix else []) + [
        ROOT / "tools" / "node_modules" / "gltf-validator"]
    return next((c for c in candidates if (c / "package.json").is_file()), None)


def validate(path: Path) -> dict:
    """The validator's issue summary for ``path`` (skips the test when it is not installed)."""
    package = _validator()
    if shutil.which("node") is None or package is None:
        pytest.skip("Khronos glTF Validator not available: needs node and `npm install --prefix tools "
                    "gltf-validator` (or GLTF_VALIDATOR_PREFIX)")
    result = subprocess.run(["node", "-e", _VALIDATE_JS, str(package), str(path)], capture_output=True, text=True,
                            timeout=120, check=True)
    return json.loads(result.stdout)


def _json_chunk(path: Path) -> dict:
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<III", data)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    chunk_length, _ = struct.unpack_from("<II", data, 12)
    return json.loads(data[20:20 + chunk_length])


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    work = make_workspace(tmp_path_factory.mktemp("glb"), images=1, plan=False, stats=False)
    report_workspace(work)
    return work / "report" / "model.glb", json.loads((work / "projection" / "cracks.json").read_text())["cracks"]


def test_glb_reloads_with_a_node_per_crack(model):
    path, cracks = model
    scene = trimesh.load(path)
    names = set(scene.graph.nodes_geometry)
    assert names == {"structure"} | {c["id"] for c in cracks}
    # ENU (x, y, z) is stored as (x, z, -y): the 10 m tower stands along +Y.
    low, high = scene.geometry["structure"].bounds
    assert high[1] == pytest.approx(10.0, abs=1e-3) and low[1] == pytest.approx(0.0, abs=1e-3)
    first = np.asarray(cracks[0]["polyline_m"][0])
    crack_mesh = scene.geometry[cracks[0]["id"]]
    assert np.linalg.norm(crack_mesh.vertices - first[[0, 2, 1]] * [1, 1, -1], axis=1).min() < 0.02


def test_glb_extras_carry_measurements_and_frame(model):
    path, cracks = model
    document = _json_chunk(path)
    extras = document["scenes"][0]["extras"]
    assert extras["frame"] == "ENU" and extras["up_axis"] == "+Y" and extras["origin"]["lat"] == 52.1
    nodes = {n["name"]: n for n in document["nodes"]}
    for crack in cracks:
        node_extras = nodes[crack["id"]]["extras"]
        for key in ("length_mm", "max_width_mm", "mean_width_mm", "location", "orientation"):
            assert node_extras[key] == crack[key]


def test_glb_passes_the_khronos_validator(model):
    issues = validate(model[0])
    assert issues["numErrors"] == 0, issues["messages"][:10]
    assert issues["numWarnings"] == 0, issues["messages"][:10]


def test_glb_without_mesh_or_cracks_is_valid(tmp_path):
    work = make_workspace(tmp_path, cracks=[], images=0, mesh=False, plan=False, stats=False)
    report_workspace(work)
    assert validate(work / "report" / "model.glb")["numErrors"] == 0
