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

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from pipeline.commands import report_workspace
from reports.glb import glb_bytes
from reports.rating import width_classes
from reports.texture import texture_mesh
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


# A textured model from a tiny synthetic scene: a 0.4 m wall in the plane y = 0 facing south (-y), seen
# by three pinhole cameras 1 m south of it, 1 mm a pixel, with a dark vertical line painted at x = LINE_X.
LINE_X, LINE_HALF_WIDTH = 0.05, 0.002
WALL = 0.2


def _wall(cells: int = 16) -> trimesh.Trimesh:
    x, z = np.meshgrid(np.linspace(-WALL, WALL, cells + 1), np.linspace(-WALL, WALL, cells + 1))
    vertices = np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])
    i = (np.arange(cells)[:, None] * (cells + 1) + np.arange(cells)[None, :]).ravel()
    # Wound so that the normals face -y, towards the cameras.
    faces = np.vstack([np.column_stack([i, i + 1, i + cells + 2]), np.column_stack([i, i + cells + 2, i + cells + 1])])
    return trimesh.Trimesh(vertices, faces, process=False)


def _views(folder: Path) -> dict[str, object]:
    """Three cameras at y = -1 m looking north (+y), and their images of the painted wall."""
    import pycolmap

    from projection.raycast import PosedCamera

    width, height, focal = 640, 480, 1000.0
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # x east, y down, z north
    views = {}
    for k, x in enumerate((-0.12, 0.0, 0.1)):
        camera = pycolmap.Camera(model="PINHOLE", width=width, height=height,
                                 params=[focal, focal, width / 2, height / 2])
        centre = np.array([x, -1.0, 0.02 * k])
        view = PosedCamera(camera, np.column_stack([rotation, -rotation @ centre]))
        columns, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        rays = view.ray_directions(np.column_stack([columns.ravel(), rows.ravel()]))
        hit = centre + rays * (-centre[1] / rays[:, 1])[:, None]
        grey = np.where(np.abs(hit[:, 0] - LINE_X) < LINE_HALF_WIDTH, 40, 190 + 20 * np.sin(hit[:, 2] * 60))
        name = f"view{k}.png"
        cv2.imwrite(str(folder / name), np.repeat(grey.reshape(height, width, 1), 3, axis=2).astype(np.uint8))
        views[name] = view
    return views


@pytest.fixture(scope="module")
def textured(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    folder = tmp_path_factory.mktemp("textured")
    views = _views(folder)
    wall = _wall()
    texture = texture_mesh(wall.vertices, wall.faces, wall.vertex_normals, views, lambda name: folder / name,
                           gsd_mm=1.0, max_px=2048)
    cracks = [{"id": "C001", "polyline_m": [[LINE_X, 0.0, -0.1], [LINE_X, 0.0, 0.1]], "widths_mm": [4.0, 4.0],
               "length_mm": 200.0, "max_width_mm": 4.0}]
    path = folder / "model.glb"
    path.write_bytes(glb_bytes(wall, cracks, width_classes([0.2, 0.3, 1.0]), 1.0, None, {}, texture=texture,
                               view_centres=np.array([v.centre for v in views.values()])))
    return path, texture


def test_textured_glb_passes_the_validator_with_a_jpeg_texture(textured):
    path, texture = textured
    issues = validate(path)
    assert issues["numErrors"] == 0, issues["messages"][:10]
    assert issues["numWarnings"] == 0, issues["messages"][:10]
    document = _json_chunk(path)
    (image,) = document["images"]
    assert image["mimeType"] == "image/jpeg" and texture.jpeg[:3] == b"\xff\xd8\xff"
    structure = document["meshes"][0]["primitives"][0]
    assert "TEXCOORD_0" in structure["attributes"] and "COLOR_0" not in structure["attributes"]
    assert document["materials"][structure["material"]]["pbrMetallicRoughness"]["baseColorTexture"]["index"] == 0
    assert texture.views_used == 3 and texture.texel_mm == pytest.approx(1.0)
    # The crack's node keeps its measurements next to the textured structure.
    assert {n["name"]: n for n in document["nodes"]}["C001"]["extras"]["length_mm"] == 200.0


def test_texture_is_dark_on_the_painted_line(textured):
    from tests.benchmarks.bench_texture import crack_contrast, read_structure

    model = read_structure(textured[0])
    on, beside = crack_contrast(model, np.array([[LINE_X, 0.0, -0.15], [LINE_X, 0.0, 0.15]]), 0.005, 0.002)
    assert on.mean() < 80 and beside.mean() > 160
    assert np.all(on < beside - 60)


def test_camera_looks_at_the_wall_from_the_photos_side(textured):
    document = _json_chunk(textured[0])
    node = next(n for n in document["nodes"] if "camera" in n)
    assert document["cameras"][node["camera"]]["type"] == "perspective"
    eye = np.array(node["translation"])
    assert eye[2] > 0.3  # glTF +Z is ENU south (-y): the side of the cameras
    # Local -Z, rotated, points from the eye to the wall's centre.
    forward = Rotation.from_quat(node["rotation"]).apply([0.0, 0.0, -1.0])
    assert forward @ (-eye / np.linalg.norm(eye)) == pytest.approx(1.0, abs=1e-6)


def test_no_images_no_texture(tmp_path):
    wall = _wall(2)
    views = _views(tmp_path)
    assert texture_mesh(wall.vertices, wall.faces, wall.vertex_normals, views, lambda name: None, 1.0, 512) is None
