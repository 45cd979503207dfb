"""Segmentation truth a simulated mission does not write itself: joint masks and crack widths in pixels.

``write_seg_truth(data_dir, scene)`` reads what ``simulate`` left in ``data_dir``
(``truth/cameras.txt``, ``truth/images.txt``, ``ground_truth.json``) and the scene it
was rendered from, and writes beside ``truth/masks/``:

- ``truth/joints/<stem>.png``: 8-bit, image size, 255 where the pixel's footprint touches
  a joint's darkening (the joint band plus its soft edge, ``concrete.JOINT_SOFTNESS_M``).
  Seed 002 names joints and stains as the linear look-alikes a tower detector must
  reject; this mask lets ``segmentation.metrics`` count detections that lie on them.
- ``truth/widths/<stem>.json`` (``towerscan.sim-widths/1``): the true crack centre lines
  as seen in the image, ``{schema, image, width_px, height_px, lines: [{crack,
  points_px: [[u, v], ...], width_px: [...]}]}``, pixel coordinates in COLMAP's
  convention (the top-left pixel's centre is (0.5, 0.5)), one line per run of visible
  vertices of a crack path (main or branch).

The true width in pixels at a path vertex P is the image distance, across the projected
crack, between the two edge lines: with T the path tangent, N the surface normal and
B = N x T the in-surface normal of the crack, the edges pass through P +- (w/2) B;
projecting both and taking their separation along the image normal of the projected
crack gives w / |n^T J| (J the pixel-to-surface Jacobian), the same band width the
renderer's coverage integrates (``simulator.coverage``), so the figure is exact
wherever the projection is locally affine (everywhere at 1 mm vertex spacing).

Visibility: a vertex is kept when it projects inside the image, in front of the camera,
and faces it (its outward normal, read from the ray-cast surface at its pixel, points
towards the camera centre); the simulator's structures are convex, so nothing else can
hide it.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from core.atomic import write_bytes_atomic, write_json_atomic
from core.errors import UserError
from flightplan.spec import JointSpec
from geometry.chart import CAP_TOP
from geometry.optics import Intrinsics, Pose, project
from simulator.concrete import JOINT_SOFTNESS_M, SurfaceImage
from simulator.render import Renderer
from simulator.scene import inspected_areas, load_scene, stain_area

WIDTHS_SCHEMA = "towerscan.sim-widths/1"


def read_truth_cameras(folder: Path) -> tuple[Intrinsics, list[tuple[str, Pose]]]:
    """The true cameras of ``truth/`` (the COLMAP text model ``truth.write_colmap_model`` writes), in image order."""
    folder = Path(folder)
    model = pycolmap.Reconstruction()
    model.read_text(folder)
    if model.num_cameras() != 1:
        raise UserError(f"{folder / 'cameras.txt'}: expected one camera, found {model.num_cameras()}")
    camera = next(iter(model.cameras.values()))
    name, p = camera.model.name, [float(v) for v in camera.params]
    if name == "PINHOLE":
        intr = Intrinsics(camera.width, camera.height, p[0], p[1], p[2], p[3])
    elif name == "SIMPLE_RADIAL":
        intr = Intrinsics(camera.width, camera.height, p[0], p[0], p[1], p[2], p[3])
    elif name == "OPENCV":
        intr = Intrinsics(camera.width, camera.height, p[0], p[1], p[2], p[3], p[4])
    else:
        raise UserError(f"{folder / 'cameras.txt'}: camera model {name} is not one the simulator writes")
    images = sorted(model.images.values(), key=lambda image: image.image_id)
    return intr, [(image.name, Pose(rotation=image.cam_from_world().rotation.matrix(),
                                    centre=np.asarray(image.projection_center(), dtype=float))) for image in images]


def joint_mask(img: SurfaceImage, joints: list[JointSpec]) -> np.ndarray:
    """(H, W) bool: pixels of a view (``Renderer.surface_image``) whose footprint reaches a joint's darkening.

    The signed distance to a joint is ``(c2 - height) * scale_c2``, as ``Concrete._joint``
    renders it; a pixel reaches the darkening when that distance is within half the
    joint's width, half the soft edge and half the pixel's own footprint.
    """
    mask = np.zeros(img.hit.shape, bool)
    lateral = img.hit & (img.chart < CAP_TOP)  # caps have no height coordinate and no joints
    for joint in joints:
        d = np.abs((img.c2 - joint.height_m) * img.scale[1])
        mask |= lateral & (d <= joint.width_mm / 2000.0 + JOINT_SOFTNESS_M / 2.0 + img.footprint / 2.0)
    return mask


def crack_lines_px(cracks: list[dict], intr: Intrinsics, pose: Pose, normals: np.ndarray) -> list[dict]:
    """The visible runs of every truth crack path in one view, with the true width in px at each vertex.

    ``cracks`` are ``ground_truth.json`` entries (``polyline_m``, ``widths_mm``, ``branches``);
    ``normals`` (3, H, W) are the outward surface normals of the view (``SurfaceImage.normal``).
    """
    out = []
    for crack in cracks:
        for path in [crack, *crack.get("branches", [])]:
            points = np.asarray(path["polyline_m"], float)
            widths = np.asarray(path["widths_mm"], float) / 1000.0
            if len(points) < 2:
                continue
            uv, depth = project(intr, pose, points)
            inside = (depth > 0) & np.all(np.isfinite(uv), axis=1)
            inside &= (uv[:, 0] >= 0) & (uv[:, 0] < intr.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intr.height)
            if not inside.any():
                continue
            cols = np.clip(np.floor(uv[:, 0]), 0, intr.width - 1).astype(int)
            rows = np.clip(np.floor(uv[:, 1]), 0, intr.height - 1).astype(int)
            n = normals[:, rows, cols].T.astype(float)
            facing = np.einsum("ij,ij->i", pose.centre - points, n) > 0
            visible = inside & facing
            tangent = np.gradient(points, axis=0)
            tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
            across = np.cross(n, tangent)
            across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-12)
            e0, _ = project(intr, pose, points - across * widths[:, None] / 2.0)
            e1, _ = project(intr, pose, points + across * widths[:, None] / 2.0)
            t_img = np.gradient(uv, axis=0)
            t_img /= np.maximum(np.linalg.norm(t_img, axis=1, keepdims=True), 1e-12)
            n_img = np.stack([-t_img[:, 1], t_img[:, 0]], axis=1)
            width_px = np.abs(np.einsum("ij,ij->i", e1 - e0, n_img))
            # One line per run of visible vertices (a path may leave the image and come back).
            edges = np.flatnonzero(np.diff(np.r_[0, visible.astype(np.int8), 0]))
            for start, stop in zip(edges[::2], edges[1::2], strict=True):
                if stop - start < 2:
                    continue
                out.append({"crack": crack["id"], "points_px": np.round(uv[start:stop], 3).tolist(),
                            "width_px": np.round(width_px[start:stop], 4).tolist()})
    return out


def _png(mask: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


def write_seg_truth(data_dir: Path, scene_path: Path) -> Path:
    """Write ``truth/joints/*.png`` and ``truth/widths/*.json`` for every image of a simulated mission.

    ``scene_path`` must be the scene the mission was simulated from (its joints and
    structure); cracks come from ``ground_truth.json``, so random cracks are included.
    Returns ``data_dir / "truth"``.
    """
    data_dir, scene_path = Path(data_dir), Path(scene_path)
    truth = data_dir / "truth"
    if not (truth / "images.txt").exists() or not (data_dir / "ground_truth.json").exists():
        raise UserError(f"{data_dir}: not a simulated mission (no truth/images.txt or ground_truth.json)")
    spec, chart = load_scene(scene_path)
    renderer = Renderer(spec.structure, spec.surface, [], stain_area(inspected_areas(spec, chart), chart))
    cracks = json.loads((data_dir / "ground_truth.json").read_text())["cracks"]
    intr, poses = read_truth_cameras(truth)
    for name, pose in poses:
        stem = Path(name).stem
        img, _ = renderer.surface_image(intr, pose)  # one ray cast serves the joints and the normals
        write_bytes_atomic(truth / "joints" / f"{stem}.png", _png(joint_mask(img, spec.surface.joints)))
        write_json_atomic(truth / "widths" / f"{stem}.json", {
            "schema": WIDTHS_SCHEMA, "image": name, "width_px": intr.width, "height_px": intr.height,
            "lines": crack_lines_px(cracks, intr, pose, img.normal)})
    return truth
