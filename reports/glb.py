"""``model.glb``: the structure's mesh and one node per crack, written as glTF 2.0 by hand.

Written directly (not through a converter) so that every field the Khronos validator
checks is under our control: float32 positions with exact accessor min/max, unit normals,
4-byte-aligned buffer views with their targets, indices in range, padded GLB chunks.

Axes: glTF is +Y up and right-handed, so ENU (x, y, z) is written as (x, z, -y), a proper
rotation (winding and normals keep their sense). The scene's ``extras`` say so and carry the
geodetic origin and the units; each crack node is named by the crack's id and carries its
measurements (as cracks.json gives them) in ``extras``. With a :class:`reports.texture.Texture`
the structure is photo-textured (TEXCOORD_0 and a JPEG in a buffer view), else it keeps the
mesh's vertex colours or grey. The scene's camera (see :func:`default_camera`) looks at the
inspected face. Cracks are tubes coloured by the
reported width class along their length; their radius is the half-width, but at least
``min_radius_mm`` so that a 0.3 mm crack is visible on a 100 m tower.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from core import __version__
from reports.rating import WidthClass, classify, crack_class, rated_width_mm, uniform_width_mm
from reports.texture import Texture

TUBE_SIDES = 8
_ENU_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _UNSIGNED_BYTE, _UNSIGNED_INT = 5126, 5121, 5125
_STRUCTURE_GREY = (0.72, 0.72, 0.70, 1.0)
_LINEAR, _LINEAR_MIPMAP_LINEAR, _CLAMP_TO_EDGE = 9729, 9987, 33071
CAMERA_YFOV = math.radians(45.0)
CAMERA_ASPECT = 1.5


def _hex_rgba(colour: str) -> tuple[int, int, int, int]:
    value = colour.lstrip("#")
    return int(value[0:2], 16), int(value[2:4], 16), int(value[4:6], 16), 255


class _GltfBuilder:
    """Accumulates buffer views and accessors into one binary buffer."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def _view(self, data: bytes, target: int | None) -> int:
        self.blob.extend(b"\0" * (-len(self.blob) % 4))
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.blob.extend(data)
        return len(self.views) - 1

    def image(self, data: bytes) -> int:
        """A buffer view holding an image file (no target: images are not vertex data)."""
        return self._view(data, None)

    def vec2(self, values: np.ndarray) -> int:
        data = np.ascontiguousarray(values, dtype=np.float32)
        self.accessors.append({"bufferView": self._view(data.tobytes(), _ARRAY_BUFFER), "componentType": _FLOAT,
                               "count": len(data), "type": "VEC2"})
        return len(self.accessors) - 1

    def vec3(self, values: np.ndarray, with_bounds: bool = False) -> int:
        data = np.ascontiguousarray(values, dtype=np.float32)
        accessor: dict[str, Any] = {"bufferView": self._view(data.tobytes(), _ARRAY_BUFFER), "componentType": _FLOAT,
                                    "count": len(data), "type": "VEC3"}
        if with_bounds:  # bounds of the float32 values themselves, as the validator compares them
            accessor["min"] = [float(v) for v in data.min(axis=0)]
            accessor["max"] = [float(v) for v in data.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def colours(self, rgba: np.ndarray) -> int:
        data = np.ascontiguousarray(rgba, dtype=np.uint8)
        self.accessors.append({"bufferView": self._view(data.tobytes(), _ARRAY_BUFFER),
                               "componentType": _UNSIGNED_BYTE, "normalized": True, "count": len(data),
                               "type": "VEC4"})
        return len(self.accessors) - 1

    def indices(self, faces: np.ndarray) -> int:
        data = np.ascontiguousarray(faces, dtype=np.uint32).reshape(-1)
        self.accessors.append({"bufferView": self._view(data.tobytes(), _ELEMENT_ARRAY_BUFFER),
                               "componentType": _UNSIGNED_INT, "count": len(data), "type": "SCALAR",
                               "min": [int(data.min())], "max": [int(data.max())]})
        return len(self.accessors) - 1

    def primitive(self, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, rgba: np.ndarray | None,
                  material: int, uv: np.ndarray | None = None) -> dict[str, Any]:
        """A triangle primitive from ENU arrays (converted to glTF axes here); ``uv``: TEXCOORD_0."""
        attributes = {"POSITION": self.vec3(vertices @ _ENU_TO_GLTF.T, with_bounds=True),
                      "NORMAL": self.vec3(_unit(normals @ _ENU_TO_GLTF.T))}
        if rgba is not None:
            attributes["COLOR_0"] = self.colours(rgba)
        if uv is not None:
            attributes["TEXCOORD_0"] = self.vec2(uv)
        return {"attributes": attributes, "indices": self.indices(faces), "material": material, "mode": 4}


def _unit(vectors: np.ndarray) -> np.ndarray:
    """Unit vectors in float32 (a zero vector becomes +Y, which the validator accepts)."""
    vectors = np.asarray(vectors, dtype=np.float64)
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    safe = np.where(norm > 1e-12, vectors / np.maximum(norm, 1e-300), np.array([0.0, 1.0, 0.0]))
    return safe.astype(np.float32)


def _perpendicular(t: np.ndarray) -> np.ndarray:
    helper = np.array([0.0, 0.0, 1.0]) if abs(t[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(t, helper)
    return n / np.linalg.norm(n)


def tube(points: np.ndarray, radii: np.ndarray, rgba: np.ndarray,
         sides: int = TUBE_SIDES) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A closed tube along a polyline: (vertices, normals, faces, colours), rings framed by parallel transport."""
    points = np.asarray(points, dtype=float)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9])
    points, radii, rgba = points[keep], np.asarray(radii, dtype=float)[keep], np.asarray(rgba)[keep]
    if len(points) < 2:  # a crack shorter than a nanometre: a tiny stub so it still has geometry
        points = np.vstack([points[0], points[0] + [0.0, 0.0, 1e-3]])
        radii, rgba = np.repeat(radii[:1], 2), np.repeat(rgba[:1], 2, axis=0)
    segment = np.diff(points, axis=0)
    segment /= np.linalg.norm(segment, axis=1, keepdims=True)
    tangents = np.vstack([segment[0], segment[:-1] + segment[1:], segment[-1]])
    tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
    normal = _perpendicular(tangents[0])
    angles = 2.0 * math.pi * np.arange(sides) / sides
    rings, ring_normals = [], []
    for point, tangent, radius in zip(points, tangents, radii, strict=True):
        normal = normal - (normal @ tangent) * tangent
        normal = normal / np.linalg.norm(normal) if np.linalg.norm(normal) > 1e-9 else _perpendicular(tangent)
        binormal = np.cross(tangent, normal)
        directions = np.cos(angles)[:, None] * normal + np.sin(angles)[:, None] * binormal
        rings.append(point + radius * directions)
        ring_normals.append(directions)
    n = len(points)
    vertices = np.vstack(rings)
    normals = np.vstack(ring_normals)
    colours = np.repeat(rgba, sides, axis=0)
    i = np.arange(n - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    a, b = i + j, i + (j + 1) % sides
    faces = np.stack([np.stack([a, b, b + sides], -1), np.stack([a, b + sides, a + sides], -1)], 2).reshape(-1, 3)
    # End caps: their own vertices (normals along the axis) and a centre point each.
    cap_faces = []
    for end, sign in ((0, -1.0), (n - 1, 1.0)):
        start = len(vertices)
        ring = rings[end]
        vertices = np.vstack([vertices, ring, points[end][None]])
        normals = np.vstack([normals, np.repeat(sign * tangents[end][None], sides + 1, axis=0)])
        colours = np.vstack([colours, np.repeat(rgba[end][None], sides + 1, axis=0)])
        centre = start + sides
        for k in range(sides):
            p, q = start + k, start + (k + 1) % sides
            cap_faces.append((centre, q, p) if sign < 0 else (centre, p, q))
    return vertices, normals, np.vstack([faces, np.array(cap_faces)]), colours


def crack_geometry(crack: dict[str, Any], classes: list[WidthClass], gsd_mm: float | None,
                   min_radius_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tubes of a crack's main path and branches, merged, coloured by the width class at each point (one colour
    along a crack below resolution or reclassed by the inspector: its class's)."""
    pieces = []
    uniform = uniform_width_mm(crack, classes, gsd_mm)
    for part in [crack, *crack.get("branches", [])]:
        widths = np.asarray(part["widths_mm"], dtype=float)
        if crack.get("below_resolution"):
            widths = np.full_like(widths, rated_width_mm(crack, gsd_mm))
        coloured_by = widths if uniform is None else np.full_like(widths, uniform)
        rgba = np.array([_hex_rgba(classify(float(w), classes).colour) for w in coloured_by], dtype=np.uint8)
        radii = np.maximum(widths / 2.0, min_radius_mm) / 1000.0
        pieces.append(tube(np.asarray(part["polyline_m"], dtype=float), radii, rgba))
    offset = 0
    faces = []
    for vertices, _, part_faces, _ in pieces:
        faces.append(part_faces + offset)
        offset += len(vertices)
    return (np.vstack([p[0] for p in pieces]), np.vstack([p[1] for p in pieces]), np.vstack(faces),
            np.vstack([p[3] for p in pieces]))


def crack_extras(crack: dict[str, Any], classes: list[WidthClass], gsd_mm: float | None,
                 note: str | None) -> dict[str, Any]:
    """The measurements carried on a crack's node (as reported; JSON-safe)."""
    keys = ("id", "length_mm", "max_width_mm", "mean_width_mm", "median_width_mm", "p95_width_mm", "area_mm2",
            "width_uncertainty_mm", "below_resolution", "orientation", "location", "images", "confidence")
    cls = crack_class(crack, classes, gsd_mm)
    extras = {key: crack[key] for key in keys if key in crack}
    extras.update(width_class=cls.number, width_class_range=cls.label, units={"length": "mm", "width": "mm"})
    if note:
        extras["review_note"] = note
    return extras


def default_camera(vertices: np.ndarray | None, cracks: list[dict[str, Any]],
                   view_centres: np.ndarray | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The scene's camera (glTF ``cameras`` entry, node) looking at the centre of the mesh's bounding box.

    It stands on the side the photos were taken from: along the mean of the unit directions from the
    centre to the views. Without views (or with views all round, whose directions cancel) it stands on
    the side of the cracks, the horizontal direction from the centre to their mean point; failing that,
    south of the centre looking north, glTF's default view (-Z is north). It is backed off until the
    bounding sphere fits its vertical field of view.
    """
    crack_points = [np.asarray(part["polyline_m"], dtype=float).reshape(-1, 3)
                    for crack in cracks for part in [crack, *crack.get("branches", [])]]
    mesh_points = [np.asarray(vertices, dtype=float)] if vertices is not None and len(vertices) else []
    cloud = np.vstack(mesh_points + crack_points) if mesh_points or crack_points else np.zeros((1, 3))
    low, high = cloud.min(axis=0), cloud.max(axis=0)
    centre, radius = (low + high) / 2, max(float(np.linalg.norm(high - low)) / 2, 1e-3)
    direction = np.zeros(3)
    if view_centres is not None and len(view_centres):
        to_views = np.asarray(view_centres, dtype=float) - centre
        direction = (to_views / np.maximum(np.linalg.norm(to_views, axis=1, keepdims=True), 1e-12)).mean(axis=0)
    if np.linalg.norm(direction) < 0.1 and crack_points:
        direction = np.array([*(np.vstack(crack_points).mean(axis=0) - centre)[:2], 0.0])
    if np.linalg.norm(direction) < 1e-6 * radius:
        direction = np.array([0.0, -1.0, 0.0])
    direction /= np.linalg.norm(direction)
    distance = radius / math.sin(CAMERA_YFOV / 2)
    eye = centre + distance * direction
    # glTF cameras look down their local -Z with +Y up: local Z is the direction to the eye (glTF axes).
    back = _ENU_TO_GLTF @ direction
    up = np.array([0.0, 1.0, 0.0]) if abs(back[1]) < 0.99 else np.array([0.0, 0.0, -1.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    quaternion = Rotation.from_matrix(np.column_stack([right, np.cross(back, right), back])).as_quat()
    quaternion /= np.linalg.norm(quaternion)
    camera = {"name": "inspected face", "type": "perspective",
              "perspective": {"yfov": CAMERA_YFOV, "aspectRatio": CAMERA_ASPECT,
                              "znear": 0.01 * distance, "zfar": distance + 4 * radius}}
    node = {"name": "camera", "camera": 0, "translation": [float(v) for v in _ENU_TO_GLTF @ eye],
            "rotation": [float(v) for v in quaternion]}
    return camera, node


def glb_bytes(mesh: trimesh.Trimesh | None, cracks: list[dict[str, Any]], classes: list[WidthClass],
              gsd_mm: float | None, origin: dict[str, float] | None, notes: dict[str, str],
              min_radius_mm: float = 10.0, mesh_colours: np.ndarray | None = None, texture: Texture | None = None,
              view_centres: np.ndarray | None = None) -> bytes:
    """The GLB file: node ``structure`` (if a mesh is given), one node per crack, named by id, and a camera.

    ``texture``: the mesh's photo texture (then ``mesh_colours`` is not used); ``view_centres`` (n, 3): where
    the photos were taken from, for the camera (see :func:`default_camera`).
    """
    builder = _GltfBuilder()
    plain = mesh_colours is None and texture is None
    structure_material: dict[str, Any] = {
        "name": "structure", "doubleSided": True,
        "pbrMetallicRoughness": {"baseColorFactor": list(_STRUCTURE_GREY if plain else (1.0, 1.0, 1.0, 1.0)),
                                 "metallicFactor": 0.0, "roughnessFactor": 0.9}}
    materials = [
        structure_material,
        {"name": "crack", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0,
                                                   "roughnessFactor": 0.5}},
    ]
    meshes: list[dict[str, Any]] = []
    nodes: list[dict[str, Any]] = []
    textures: dict[str, Any] = {}
    if mesh is not None:
        vertices, normals, faces = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals), np.asarray(mesh.faces)
        if texture is not None:
            # xatlas splits vertices along chart seams: each copy keeps its source's position and normal.
            vertices, normals, faces = vertices[texture.vertex_source], normals[texture.vertex_source], texture.faces
            structure_material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": 0, "texCoord": 0}
            textures = {"samplers": [{"magFilter": _LINEAR, "minFilter": _LINEAR_MIPMAP_LINEAR,
                                      "wrapS": _CLAMP_TO_EDGE, "wrapT": _CLAMP_TO_EDGE}],
                        "images": [{"name": "photo texture", "bufferView": builder.image(texture.jpeg),
                                    "mimeType": "image/jpeg"}],
                        "textures": [{"sampler": 0, "source": 0}]}
        primitive = builder.primitive(vertices, normals, faces, None if texture is not None else mesh_colours,
                                      material=0, uv=texture.uv if texture is not None else None)
        meshes.append({"name": "structure", "primitives": [primitive]})
        nodes.append({"name": "structure", "mesh": 0})
    for crack in cracks:
        vertices, normals, faces, rgba = crack_geometry(crack, classes, gsd_mm, min_radius_mm)
        meshes.append({"name": crack["id"], "primitives": [builder.primitive(vertices, normals, faces, rgba, 1)]})
        nodes.append({"name": crack["id"], "mesh": len(meshes) - 1,
                      "extras": crack_extras(crack, classes, gsd_mm, notes.get(crack["id"]))})
    scene_extras = {
        "generator": f"towerscan {__version__}",
        "units": "metres (geometry); millimetres (crack measurements, fields ending in _mm)",
        "frame": "ENU", "up_axis": "+Y",
        "axes": "glTF (X, Y, Z) = ENU (x, z, -y): +X east, +Y up, -Z north",
        "origin": origin,
        "origin_note": "geodetic origin of the ENU frame: WGS84 lat, lon (deg), ellipsoidal alt_m",
        "width_classes_mm": [c.lower_mm for c in classes[1:]],
        "crack_tube_radius": f"half the reported width, at least {min_radius_mm:g} mm (for visibility)",
        "cracks": len(cracks),
    }
    if texture is not None:
        scene_extras["texture"] = {"size_px": list(texture.size), "texel_mm": round(texture.texel_mm, 3),
                                   "images": texture.views_used}
    scene: dict[str, Any] = {"name": "towerscan inspection", "extras": scene_extras}
    document: dict[str, Any] = {"asset": {"version": "2.0", "generator": f"towerscan {__version__} reports.glb"},
                                "scene": 0, "scenes": [scene]}
    if meshes:  # glTF forbids empty arrays: a model with neither mesh nor cracks is a bare scene
        camera, camera_node = default_camera(mesh.vertices if mesh is not None else None, cracks, view_centres)
        nodes.append(camera_node)
        scene["nodes"] = list(range(len(nodes)))
        document.update(nodes=nodes, meshes=meshes, materials=materials, cameras=[camera], **textures,
                        accessors=builder.accessors, bufferViews=builder.views,
                        buffers=[{"byteLength": len(builder.blob)}])
    return _pack(document, bytes(builder.blob))


def _pack(document: dict[str, Any], blob: bytes) -> bytes:
    """GLB container: header, JSON chunk padded with spaces, BIN chunk padded with zeros."""
    text = json.dumps(document, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if blob:
        blob += b"\0" * (-len(blob) % 4)
        chunks += struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks
