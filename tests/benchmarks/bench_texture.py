"""Benchmark: is model.glb's photo texture darker along each true crack than 5 mm beside it? (issue 26).

usage: python tests/benchmarks/bench_texture.py -w WORK [--json OUT.json] [--offset-mm 5] [--step-mm 2]

WORK is a finished workspace with the simulator's truth, ``WORK/data/ground_truth.json``
(crack polylines in ENU metres, the report's frame). Each true crack (main path and branches)
is resampled every ``--step-mm``; at each point the texture is sampled on the crack and at
``--offset-mm`` on either side, along the surface: perpendicular to the crack within the
tangent plane of the nearest face of the GLB's mesh, the offset point put back on the mesh.
A point's texel: nearest face, barycentric coordinates, the face's interpolated TEXCOORD_0,
a bilinear read of the texture's grey levels. Rows: crack id, points, mean grey level on the
crack, beside it, and their ratio (below 1: the crack is darker).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}


@dataclass(frozen=True)
class TexturedMesh:
    """The ``structure`` primitive of a GLB, in ENU metres, with its texture."""

    vertices: np.ndarray
    """(n, 3) ENU metres."""
    faces: np.ndarray
    uv: np.ndarray
    """(n, 2) TEXCOORD_0 per vertex, glTF's convention ((0, 0) top-left)."""
    grey: np.ndarray
    """(height, width) float32 grey levels of the base colour texture."""
    mime_type: str

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest surface points (n, 3), their faces (n,) and barycentric coordinates (n, 3)."""
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                            o3d.core.Tensor(self.faces.astype(np.uint32)))
        answer = scene.compute_closest_points(o3d.core.Tensor(np.asarray(points, dtype=np.float32)))
        face = answer["primitive_ids"].numpy().astype(np.int64)
        u, v = answer["primitive_uvs"].numpy().astype(float).T  # weights of the second and third corner
        return answer["points"].numpy().astype(float), face, np.column_stack([1.0 - u - v, u, v])

    def face_normals(self, faces: np.ndarray) -> np.ndarray:
        """Unit normals (n, 3) of ``faces``."""
        a, b, c = (self.vertices[self.faces[faces, k]] for k in range(3))
        normals = np.cross(b - a, c - a)
        return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)


def read_structure(path: Path) -> TexturedMesh:
    """The textured ``structure`` mesh of a GLB written by reports.glb (raises KeyError when untextured)."""
    data = Path(path).read_bytes()
    json_length = struct.unpack_from("<I", data, 12)[0]
    document = json.loads(data[20:20 + json_length])
    blob_at = 20 + json_length + 8
    views = document["bufferViews"]

    def view_bytes(index: int) -> bytes:
        view = views[index]
        start = blob_at + view.get("byteOffset", 0)
        return data[start:start + view["byteLength"]]

    def accessor(index: int) -> np.ndarray:
        spec = document["accessors"][index]
        values = np.frombuffer(view_bytes(spec["bufferView"]), dtype=_DTYPES[spec["componentType"]],
                               count=spec["count"] * _COMPONENTS[spec["type"]], offset=spec.get("byteOffset", 0))
        return values.reshape(spec["count"], -1)

    mesh_index = next(node["mesh"] for node in document["nodes"] if node.get("name") == "structure")
    primitive = document["meshes"][mesh_index]["primitives"][0]
    positions = accessor(primitive["attributes"]["POSITION"]).astype(float)
    vertices = np.column_stack([positions[:, 0], -positions[:, 2], positions[:, 1]])  # glTF (x, z, -y) back to ENU
    faces = accessor(primitive["indices"]).reshape(-1, 3).astype(np.int64)
    uv = accessor(primitive["attributes"]["TEXCOORD_0"]).astype(float)
    material = document["materials"][primitive["material"]]
    texture = document["textures"][material["pbrMetallicRoughness"]["baseColorTexture"]["index"]]
    image = document["images"][texture["source"]]
    pixels = cv2.imdecode(np.frombuffer(view_bytes(image["bufferView"]), np.uint8), cv2.IMREAD_GRAYSCALE)
    return TexturedMesh(vertices, faces, uv, pixels.astype(np.float32), image["mimeType"])


def sample_texture(textured: TexturedMesh, points: np.ndarray) -> np.ndarray:
    """Bilinear grey levels (n,) of the texture at the surface points nearest to ``points`` (n, 3)."""
    _, face, barycentric = textured.closest(points)
    uv = np.einsum("ij,ijk->ik", barycentric, textured.uv[textured.faces[face]])
    height, width = textured.grey.shape
    map_xy = (uv * [width, height] - 0.5).astype(np.float32)  # texel centres at +0.5; cv2's at integers
    return cv2.remap(textured.grey, map_xy[:, :1], map_xy[:, 1:], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).ravel()


def resample(polyline: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step_m`` along a polyline (its ends included) and the unit tangents there."""
    polyline = np.asarray(polyline, dtype=float)
    lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    at = np.linspace(0.0, lengths[-1], max(int(lengths[-1] / step_m) + 1, 2))
    points = np.column_stack([np.interp(at, lengths, polyline[:, k]) for k in range(3)])
    tangents = np.gradient(points, axis=0)
    return points, tangents / np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)


def crack_contrast(textured: TexturedMesh, polyline: np.ndarray, offset_m: float,
                   step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Grey levels on a crack's points (n,) and beside them, both sides averaged (n,)."""
    points, tangents = resample(polyline, step_m)
    _, face, _ = textured.closest(points)
    normals = textured.face_normals(face)
    across = np.cross(normals, tangents)  # in the tangent plane, perpendicular to the crack
    across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-12)
    on = sample_texture(textured, points)
    beside = (sample_texture(textured, points + offset_m * across)
              + sample_texture(textured, points - offset_m * across)) / 2
    return on, beside


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-w", "--workspace", type=Path, required=True, help="a finished workspace with data/")
    parser.add_argument("--json", type=Path, help="write the rows here")
    parser.add_argument("--offset-mm", type=float, default=5.0, help="distance beside the crack")
    parser.add_argument("--step-mm", type=float, default=2.0, help="spacing of the samples along a crack")
    args = parser.parse_args(argv)
    truth = json.loads((args.workspace / "data" / "ground_truth.json").read_text())
    textured = read_structure(args.workspace / "report" / "model.glb")
    rows = []
    for crack in truth["cracks"]:
        parts = [crack, *crack.get("branches", [])]
        samples = [crack_contrast(textured, np.asarray(part["polyline_m"]), args.offset_mm / 1000,
                                  args.step_mm / 1000) for part in parts]
        on = np.concatenate([s[0] for s in samples])
        beside = np.concatenate([s[1] for s in samples])
        rows.append({"id": crack["id"], "points": len(on), "on_crack": round(float(on.mean()), 2),
                     "beside": round(float(beside.mean()), 2), "ratio": round(float(on.mean() / beside.mean()), 3),
                     "darker_share": round(float(np.mean(on < beside)), 3)})
    print(f"texture {textured.grey.shape[1]}x{textured.grey.shape[0]} ({textured.mime_type}); "
          f"{args.offset_mm:g} mm beside the true cracks")
    print(f"{'crack':<8}{'points':>8}{'on crack':>10}{'beside':>10}{'ratio':>8}{'darker':>8}")
    for row in rows:
        print(f"{row['id']:<8}{row['points']:>8}{row['on_crack']:>10.1f}{row['beside']:>10.1f}{row['ratio']:>8.3f}"
              f"{row['darker_share']:>8.1%}")
    if args.json:
        args.json.write_text(json.dumps({"offset_mm": args.offset_mm, "cracks": rows}, indent=2))
    return 0 if all(row["ratio"] < 1 for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
