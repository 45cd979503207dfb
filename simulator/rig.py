"""The ``simulate-rig`` stage: a stereo pair of one surface point, its calibration boards and its truth.

``towerscan simulate-rig SCENE.yaml -o DATA/`` (CONTRACTS.md, "Rig scenes and pair measurement")
renders the scene's ``rig`` into ``DATA/``:

- ``left/pair_000.jpg``, ``right/pair_000.jpg``: the structure seen by both cameras, through the
  mission simulator's renderer (concrete, cracks, distractors) and sensor (noise, blur, JPEG);
- ``rig.yaml`` (``towerscan.rig/1``): the true calibration, in OpenCV's conventions;
- ``calibration/left|right/board_<nnn>.jpg``: a chessboard at ``board_poses`` random poses seen
  whole by both cameras, and ``calibration/board.yaml`` ({cols, rows, square_mm});
- ``ground_truth.json`` (``towerscan.cracks/1``, ``frame: "camera"``): the cracks and distractors
  in the left camera's frame (x right, y down, z forward, metres), the surface plane at the
  target and the distance along the optical axis.

Pixel coordinates: the renderer's are COLMAP's (the top-left pixel's centre is (0.5, 0.5));
``rig.yaml`` holds OpenCV's, whose top-left pixel centre is (0, 0), so its principal point is
half a pixel less. Every file is written atomically; the same inputs give the same bytes.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from core.atomic import write_bytes_atomic, write_json_atomic, write_text_atomic
from core.errors import UserError
from flightplan.spec import BoardSpec, RigSpec, SimulationSpec
from geometry.chart import Chart
from geometry.optics import Intrinsics, Pose, camera_rays, intrinsics_from_camera, pose_from_attitude, project
from geometry.structures import heading_towards_deg
from simulator.cracks import Crack, CrackPath, build_crack
from simulator.render import Renderer, Rendering
from simulator.scene import inspected_areas, read_scene, stain_area, where
from simulator.sensor import auto_exposure_gain, develop, encode_jpeg, vignetting
from simulator.truth import CRACKS_SCHEMA, crack_truth

log = logging.getLogger(__name__)

RIG_SCHEMA = "towerscan.rig/1"
PAIR_STEM = "pair_000"
"""The one pair a rig scene gives (the name leaves room for more targets)."""
TARGET_TOLERANCE_M = 1e-3
"""A camera's line of sight to the target must first meet the structure this close to it, or the view is blocked."""
BOARD_WHITE, BOARD_BLACK, BOARD_BACKGROUND = 0.8, 0.05, 0.3
"""Linear radiance of the board's white and black squares and of the room behind it."""
BOARD_IMAGE_FRACTION = (0.35, 0.6)
"""Range of the board's width (with its white margin) as a fraction of the image width."""
BOARD_TILT_DEG, BOARD_ROLL_DEG = 35.0, 15.0
"""Largest turn of the board about its horizontal and vertical axes, and about the line of sight."""
BOARD_IMAGE_MARGIN = 0.03
"""The board's outer edge stays this fraction of the image size inside both images."""
BOARD_TRIES = 200
"""Draws per wanted board pose before the rig is declared unable to see a whole board in both cameras (the example
rig keeps about one draw in twelve)."""
AT_ORIGIN = Pose(rotation=np.eye(3), centre=np.zeros(3))
"""A camera at the origin of the frame points are given in (boards are placed in each camera's own frame)."""


@dataclass(frozen=True)
class RigGeometry:
    """Both cameras of a rig in the scene: the shared intrinsics, the world poses and the relative pose."""

    intrinsics: Intrinsics
    left: Pose
    right: Pose
    rotation: np.ndarray
    """R of X_right = R X_left + t (OpenCV ``stereoCalibrate``)."""
    translation: np.ndarray
    """t of X_right = R X_left + t, metres."""
    target_m: np.ndarray
    """The target on the surface, ENU."""
    normal: np.ndarray
    """The outward unit normal of the surface at the target, ENU."""


def right_from_left(baseline_m: float, toe_in_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of X_right = R X_left + t for a camera ``baseline_m`` along the left x axis, turned towards it.

    The right camera's axes in the left frame are x' = (cos a, 0, sin a), y' = y and
    z' = (-sin a, 0, cos a): its forward leans towards -x, the left camera's side.
    """
    a = math.radians(toe_in_deg)
    rotation = np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])
    return rotation, -rotation @ np.array([baseline_m, 0.0, 0.0])


def rig_geometry(rig: RigSpec, chart: Chart, intrinsics: Intrinsics) -> RigGeometry:
    """Place the rig: the left axis meets the target after ``distance_m``, turned ``tilt_deg`` from the normal."""
    chart_id, c1, c2 = chart.parse(rig.target)
    target = chart.point(chart_id, np.array(c1), np.array(c2)).reshape(3)
    normal = chart.locate(target[:, None], np.array([chart_id])).normal[:, 0].astype(float)
    inward = -normal
    # A tilt about the vertical keeps the axis' pitch (a frustum's normal leans up) and turns its heading.
    heading = heading_towards_deg(inward[:2]) + rig.tilt_deg
    pitch = math.degrees(math.asin(float(np.clip(inward[2], -1.0, 1.0))))
    h, p = math.radians(heading), math.radians(pitch)
    axis = np.array([math.sin(h) * math.cos(p), math.cos(h) * math.cos(p), math.sin(p)])
    left = pose_from_attitude(target - rig.distance_m * axis, heading, pitch)
    rotation, translation = right_from_left(rig.baseline_m, rig.toe_in_deg)
    right = Pose(rotation=rotation @ left.rotation, centre=left.centre + rig.baseline_m * left.rotation[0])
    return RigGeometry(intrinsics=intrinsics, left=left, right=right, rotation=rotation, translation=translation,
                       target_m=target, normal=normal)


def check_views(geometry: RigGeometry, renderer: Renderer, path: Path, lines: dict[tuple[Any, ...], int]) -> None:
    """Both cameras must see the target, in their image and unblocked by the structure; else a ``UserError``."""
    intr = geometry.intrinsics
    for name, pose in (("left", geometry.left), ("right", geometry.right)):
        towards = geometry.target_m - pose.centre
        distance = float(np.linalg.norm(towards))
        t, _ = renderer.caster.cast(pose.centre, (towards / distance)[:, None])
        uv, depth = project(intr, pose, geometry.target_m[None, :])
        inside = depth[0] > 0 and 0 <= uv[0, 0] <= intr.width and 0 <= uv[0, 1] <= intr.height
        if not inside or abs(float(t[0]) - distance) > TARGET_TOLERANCE_M:
            reason = "blocked by the structure" if inside else "outside its image"
            raise UserError(f"{where(path, lines, ('rig',), ('rig',))}: rig: the {name} camera's view of the target "
                            f"is {reason} (change tilt_deg, distance_m, baseline_m or toe_in_deg)")


def board_corners(board: BoardSpec) -> np.ndarray:
    """(rows x cols, 3) inner corners in the board's frame (metres, z = 0), row by row as OpenCV lists them."""
    square = board.square_mm / 1000.0
    x, y = np.meshgrid(np.arange(board.cols) * square, np.arange(board.rows) * square)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)


def _board_outline(board: BoardSpec) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x0, x1), (y0, y1)) of the board in its frame: the squares and a white margin of one square."""
    square = board.square_mm / 1000.0
    return (-2.0 * square, (board.cols + 1) * square), (-2.0 * square, (board.rows + 1) * square)


def _outline_visible(intr: Intrinsics, rotation: np.ndarray, origin: np.ndarray, board: BoardSpec) -> bool:
    """Whether the board's outline lies inside the image of a camera at the origin of the frame, margin kept."""
    (x0, x1), (y0, y1) = _board_outline(board)
    corners = np.array([[x, y, 0.0] for x in (x0, x1) for y in (y0, y1)]) @ rotation.T + origin
    uv, depth = project(intr, AT_ORIGIN, corners)
    mx, my = BOARD_IMAGE_MARGIN * intr.width, BOARD_IMAGE_MARGIN * intr.height
    return bool(np.all(depth > 0) and np.all((uv[:, 0] > mx) & (uv[:, 0] < intr.width - mx)
                                              & (uv[:, 1] > my) & (uv[:, 1] < intr.height - my)))


def board_poses(geometry: RigGeometry, board: BoardSpec, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``count`` seeded board poses (R, o) in the left frame, X_left = R X_board + o, seen whole by both cameras.

    Poses are drawn until both images hold the whole board, at most ``BOARD_TRIES`` per pose wanted
    (fewer come back from a rig whose views hardly overlap): a size in the image from
    ``BOARD_IMAGE_FRACTION``, a centre anywhere in front of the rig, turns up to ``BOARD_TILT_DEG``
    and ``BOARD_ROLL_DEG`` (the board faces the rig, its rows left to right as the images show them).
    """
    rng = np.random.default_rng([seed, 0xB0A2D])
    intr = geometry.intrinsics
    (x0, x1), (y0, y1) = _board_outline(board)
    centre_in_board = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0, 0.0])
    baseline = float(np.linalg.norm(geometry.translation))
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(BOARD_TRIES * count):
        depth = (x1 - x0) * intr.fx / (rng.uniform(*BOARD_IMAGE_FRACTION) * intr.width)
        half_w, half_h = depth * intr.width / intr.fx / 2.0, depth * intr.height / intr.fy / 2.0
        centre = np.array([baseline / 2.0 + rng.uniform(-half_w, half_w), rng.uniform(-half_h, half_h), depth])
        angles = rng.uniform(-1.0, 1.0, 3) * [BOARD_TILT_DEG, BOARD_TILT_DEG, BOARD_ROLL_DEG]
        rotation = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
        origin = centre - rotation @ centre_in_board
        right_rotation, right_origin = geometry.rotation @ rotation, geometry.rotation @ origin + geometry.translation
        if _outline_visible(intr, rotation, origin, board) and _outline_visible(intr, right_rotation, right_origin,
                                                                                 board):
            poses.append((rotation, origin))
            if len(poses) == count:
                break
    return poses


def _box_average(antiderivative: Any, x: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Mean of a function over [x - w/2, x + w/2] from its antiderivative (a pixel's box filter)."""
    half = np.maximum(width, 1e-9) / 2.0
    return (antiderivative(x + half) - antiderivative(x - half)) / (2.0 * half)


def _interval(low: float, high: float) -> Any:
    """Antiderivative of the indicator of [low, high]."""
    return lambda x: np.clip(x, low, high) - low


def _checker(low: float, high: float, square: float) -> Any:
    """Antiderivative of the +-1 square wave (+1 on [0, square)) cut to [low, high]: a triangle wave."""
    return lambda x: square * (1.0 - np.abs(np.clip(x, low, high) / square % 2.0 - 1.0))


def _board_window(intr: Intrinsics, rotation: np.ndarray, origin: np.ndarray, board: BoardSpec) -> tuple[slice, slice]:
    """(rows, cols) of the pixels the board may cover: its outline's projection, a few pixels wider.

    The outline is sampled along its edges, since radial distortion bends them.
    """
    (x0, x1), (y0, y1) = _board_outline(board)
    s = np.linspace(0.0, 1.0, 33)
    edges = np.concatenate([np.stack([x0 + s * (x1 - x0), np.full_like(s, y)], axis=-1) for y in (y0, y1)]
                           + [np.stack([np.full_like(s, x), y0 + s * (y1 - y0)], axis=-1) for x in (x0, x1)])
    points = np.column_stack([edges, np.zeros(len(edges))]) @ rotation.T + origin
    uv, depth = project(intr, AT_ORIGIN, points)
    if not np.all(depth > 0):
        return slice(0, intr.height), slice(0, intr.width)
    low, high = np.floor(uv.min(axis=0)).astype(int) - 3, np.ceil(uv.max(axis=0)).astype(int) + 3
    return (slice(max(low[1], 0), min(high[1], intr.height)), slice(max(low[0], 0), min(high[0], intr.width)))


def render_board(intr: Intrinsics, rotation: np.ndarray, origin: np.ndarray, board: BoardSpec) -> np.ndarray:
    """Linear radiance (H, W) of the chessboard at X_cam = R X_board + o, each pixel box-filtered exactly.

    The black squares are the product of the square region's indicator with (1 + sx sy) / 2,
    sx and sy the +-1 square waves along the board's axes: every factor is separable, so
    its mean over the pixel's footprint (its extent along each board axis) has a closed
    form, and the corners stay where they are to a small fraction of a pixel. Only the
    pixels round the board's outline are computed; the rest is the room behind it.
    """
    radiance = np.full((intr.height, intr.width), BOARD_BACKGROUND, np.float32)
    rows, cols = _board_window(intr, rotation, origin, board)
    rays = np.moveaxis(camera_rays(intr)[rows, cols], -1, 0)
    if rays.shape[1] < 2 or rays.shape[2] < 2:
        return radiance
    normal = rotation[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float(normal @ origin) / np.einsum("i,ihw->hw", normal, rays)
    in_front = np.isfinite(t) & (t > 0)
    hits = rays * np.where(in_front, t, 0.0)
    board_xy = np.einsum("ij,ihw->jhw", rotation, hits - origin[:, None, None])[:2]
    # The footprint of a pixel along each board axis: the extent of its parallelogram on the board.
    extent = np.abs(np.gradient(board_xy, axis=2)) + np.abs(np.gradient(board_xy, axis=1))
    square = board.square_mm / 1000.0
    (ox0, ox1), (oy0, oy1) = _board_outline(board)
    (sx0, sx1), (sy0, sy1) = (-square, board.cols * square), (-square, board.rows * square)
    x, y, wx, wy = board_xy[0], board_xy[1], extent[0], extent[1]
    on_board = _box_average(_interval(ox0, ox1), x, wx) * _box_average(_interval(oy0, oy1), y, wy)
    squares = _box_average(_interval(sx0, sx1), x, wx) * _box_average(_interval(sy0, sy1), y, wy)
    # The corner square at (-1, -1) has sx = sy = -1: black, as on a printed OpenCV board.
    signs = _box_average(_checker(sx0, sx1, square), x, wx) * _box_average(_checker(sy0, sy1, square), y, wy)
    black = (squares + signs) / 2.0
    window = BOARD_BACKGROUND + on_board * (BOARD_WHITE - BOARD_BACKGROUND) - black * (BOARD_WHITE - BOARD_BLACK)
    radiance[rows, cols] = np.where(in_front, window, BOARD_BACKGROUND)
    return radiance


def _photograph(radiance: np.ndarray, intr: Intrinsics, sim: SimulationSpec, rng: np.random.Generator,
                blur: tuple[float, float] | None) -> bytes:
    """The JPEG a camera of the rig records from linear radiance: exposure, vignetting, blur, noise."""
    gain = auto_exposure_gain(radiance, sim.exposure_sigma, rng)
    falloff = vignetting(intr.width, intr.height, intr.cx, intr.cy, sim.vignetting)
    return encode_jpeg(develop(radiance, gain, falloff, sim.noise_sigma, blur, rng), sim.jpeg_quality)


def _flow(value: Any) -> str:
    """A value in YAML's flow style, so that each matrix and each camera stays on one line."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key}: {_flow(item)}" for key, item in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_flow(item) for item in value) + "]"
    return "null" if value is None else repr(value)


def rig_document(geometry: RigGeometry, distortion_k1: float, board: BoardSpec) -> str:
    """The text of ``rig.yaml`` (``towerscan.rig/1``): OpenCV intrinsics, R, t; no calibration's RMS."""
    intr = geometry.intrinsics
    camera = {"K": [[intr.fx, 0.0, intr.cx - 0.5], [0.0, intr.fy, intr.cy - 0.5], [0.0, 0.0, 1.0]],
              "dist": [distortion_k1, 0.0, 0.0, 0.0, 0.0]}
    document = {"schema": RIG_SCHEMA, "image_size": [intr.width, intr.height], "left": camera, "right": camera,
                "R": np.round(geometry.rotation, 12).tolist(), "t": np.round(geometry.translation, 12).tolist(),
                "rms_px": None, "pairs_used": None, "board": board.model_dump()}
    lines = [f"{key}: {value if isinstance(value, str) else _flow(value)}" for key, value in document.items()]
    return "# The true calibration of a simulated rig (towerscan simulate-rig).\n" + "\n".join(lines) + "\n"


def _in_left(geometry: RigGeometry, points_enu: list[list[float]]) -> list[list[float]]:
    """ENU points as left-camera coordinates (metres), rounded as the mission truth is."""
    pose = geometry.left
    return np.round((np.asarray(points_enu) - pose.centre) @ pose.rotation.T, 6).tolist()


def rig_truth(geometry: RigGeometry, chart: Chart, cracks: list[Crack], renderings: dict[str, Rendering],
              distance_m: float, marks: list[tuple[str, CrackPath]]) -> dict[str, Any]:
    """``ground_truth.json`` of a pair: the mission truth's cracks and distractors in the left camera's frame.

    ``renderings`` maps each image's name to its rendering (which cracks it shows). The GSD is
    the one across the axis at the target (a tilted surface stretches it by 1 / cos tilt).
    """
    gsd_mm = distance_m / geometry.intrinsics.fx * 1000.0
    entries = []
    for crack in cracks:
        shown_in = [name for name, rendering in renderings.items() if rendering.crack_pixels.get(crack.id)]
        entry = crack_truth(chart, crack, shown_in, gsd_mm)
        entry["polyline_m"] = _in_left(geometry, entry["polyline_m"])
        for branch in entry["branches"]:
            branch["polyline_m"] = _in_left(geometry, branch["polyline_m"])
        entries.append(entry)
    distractors = []
    for kind, path in marks:
        points = chart.point(path.chart, path.c1, path.c2)
        distractors.append({"kind": kind, "polyline_m": _in_left(geometry, points.tolist()),
                            "widths_mm": np.round(path.widths_m * 1000.0, 5).tolist()})
    normal = geometry.left.rotation @ geometry.normal
    return {"schema": CRACKS_SCHEMA, "frame": "camera", "gsd_mm": round(gsd_mm, 5),
            "image_size": [geometry.intrinsics.width, geometry.intrinsics.height],
            "plane": {"point_m": _in_left(geometry, [geometry.target_m.tolist()])[0],
                      "normal": np.round(normal, 9).tolist()},
            "distance_m": distance_m, "cracks": entries, "distractors": distractors}


def simulate_rig(scene_path: Path, out_dir: Path, *, scale: float = 1.0) -> Path:
    """Render the scene's rig (pair, calibration boards, truth) into ``out_dir``; returns ``out_dir``.

    ``scale`` shrinks the rig camera's pixel grid (same field of view) for previews and tests.
    Bad inputs (no rig block, a target off the structure or out of sight) are :class:`UserError`.
    """
    scene_path, out_dir = Path(scene_path), Path(out_dir)
    spec, chart, lines = read_scene(scene_path)
    if spec.rig is None:
        raise UserError(f"{scene_path}: no rig block: simulate-rig needs rig: {{baseline_m, distance_m, camera, "
                        "target, ...}}")
    rig, sim = spec.rig, spec.simulation
    full = intrinsics_from_camera(rig.camera.to_camera(), sim.distortion_k1)
    intr = full.resized(max(1, round(full.width * scale)), max(1, round(full.height * scale)))
    cracks = [build_crack(crack, chart, spec.surface.seed) for crack in spec.cracks]
    renderer = Renderer(spec.structure, spec.surface, cracks, stain_area(inspected_areas(spec, chart), chart))
    geometry = rig_geometry(rig, chart, intr)
    check_views(geometry, renderer, scene_path, lines)
    poses = board_poses(geometry, rig.board, rig.board_poses, sim.seed)
    if len(poses) < rig.board_poses:  # refused before anything is written
        raise UserError(f"{where(scene_path, lines, ('rig', 'board'), ('rig',))}: rig: the cameras do not both see "
                        f"the whole {rig.board.cols}x{rig.board.rows} board of {rig.board.square_mm} mm squares often "
                        "enough (a smaller toe_in_deg or baseline_m, or a smaller board)")
    log.info("simulating the rig of %s: %d x %d px, baseline %.3f m at %.3f m", scene_path.name, intr.width,
             intr.height, rig.baseline_m, rig.distance_m)

    rng = np.random.default_rng([sim.seed, 0x21C])
    # One pair is a burst of one (the missions' rounding); both shutters fire together, so both streak alike.
    blur = ((float(rng.uniform(*sim.blur_px)) * intr.width / full.width, float(rng.uniform(0.0, 180.0)))
            if round(sim.blur_fraction) else None)
    renderings: dict[str, Rendering] = {}
    for side, pose in (("left", geometry.left), ("right", geometry.right)):
        name = f"{side}/{PAIR_STEM}.jpg"
        renderings[name] = renderer.render(intr, pose, sim.samples_per_pixel)
        write_bytes_atomic(out_dir / name, _photograph(renderings[name].radiance, intr, sim, rng, blur))

    for index, (rotation, origin) in enumerate(poses):
        for side, (to_cam_r, to_cam_t) in (("left", (np.eye(3), np.zeros(3))),
                                            ("right", (geometry.rotation, geometry.translation))):
            radiance = render_board(intr, to_cam_r @ rotation, to_cam_r @ origin + to_cam_t, rig.board)
            write_bytes_atomic(out_dir / "calibration" / side / f"board_{index:03d}.jpg",
                               _photograph(radiance, intr, sim, rng, None))
    write_text_atomic(out_dir / "calibration" / "board.yaml",
                      f"cols: {rig.board.cols}\nrows: {rig.board.rows}\nsquare_mm: {rig.board.square_mm}\n")
    write_text_atomic(out_dir / "rig.yaml", rig_document(geometry, sim.distortion_k1, rig.board))
    marks = [(mark.kind, prepared.path) for mark, prepared in zip(spec.surface.marks, renderer.marks, strict=True)]
    write_json_atomic(out_dir / "ground_truth.json",
                      rig_truth(geometry, chart, cracks, renderings, rig.distance_m, marks))
    log.info("simulated a rig pair and %d calibration pairs into %s", len(poses), out_dir)
    return out_dir
