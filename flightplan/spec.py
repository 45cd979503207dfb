"""The inspection spec YAML (CONTRACTS.md, "Inspection spec YAML"): pydantic models, strict.

Every section forbids unknown keys, so a typo such as ``standof_m`` is reported with
its file and line instead of being silently ignored (the OpenSfM pitfall, STYLE.md).
``plan`` reads structure / camera / mission / region; the simulator also reads
surface, cracks and simulation, and ``simulate-rig`` the rig.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from core.models import Strict
from core.yamlio import load_model
from geometry.camera import Camera
from geometry.specs import CameraField, Fraction, PositiveFloat, StructureSpec, camera_from_preset
from geometry.structures import FACES


class MissionSpec(Strict):
    """How to fly: distance (or the crack it must resolve), overlaps, scheme, timing."""

    standoff_m: PositiveFloat | None = None
    min_crack_width_mm: PositiveFloat | None = None
    pixels_across_crack: PositiveFloat | None = None
    overlap: Fraction = 0.6
    vertical_overlap: Fraction = 0.6
    scheme: Literal["vertical", "circumferential"] = "vertical"
    burst: Annotated[int, Field(ge=1)] = 3
    speed_m_s: PositiveFloat = 2.0
    hover_s: Annotated[float, Field(ge=0)] = 1.0
    shot_interval_s: Annotated[float, Field(ge=0)] = 0.7
    battery_min: PositiveFloat | None = None
    battery_reserve: Fraction = 0.25
    min_standoff_m: PositiveFloat = 0.5
    min_alt_agl_m: Annotated[float, Field(ge=0)] = 0.5
    max_alt_agl_m: PositiveFloat = 120.0
    allow_above_ceiling: bool = False
    corner_shots: bool = True
    corner_step_deg: Annotated[float, Field(gt=0, le=90)] = 15.0
    """Largest turn of the view between neighbouring columns round a box pier's corner (``corner_shots``).

    SIFT does not match a flat face across much foreshortening: with one corner column (45 degrees)
    the pier scene's SfM broke into face, corner and face; with two (30 degrees) into two models, one
    per face, which the sfm stage joins by georegistering each on its own, so the second face's height
    came from GPS alone (6 mm off at full size); with five (15 degrees) the pier is one model at half
    and at full size, 120 of 120 images."""
    home_m: tuple[float, float] | None = None
    """Take-off point (x, y) in the ENU frame; default: on the ground below the first stop."""

    @model_validator(mode="after")
    def _distance_given(self) -> MissionSpec:
        crack_pair = (self.min_crack_width_mm is not None, self.pixels_across_crack is not None)
        if self.standoff_m is None and crack_pair != (True, True):
            raise ValueError("give standoff_m, or min_crack_width_mm with pixels_across_crack")
        if self.standoff_m is not None and any(crack_pair):
            raise ValueError("give standoff_m or min_crack_width_mm/pixels_across_crack, not both")
        return self


class RegionSpec(Strict):
    """The part of the surface to cover; default the whole structure."""

    azimuth_deg: tuple[float, float] | None = None
    faces: list[Literal["north", "east", "south", "west"]] | None = None
    height_m: tuple[float, float] | None = None

    @model_validator(mode="after")
    def _ordered(self) -> RegionSpec:
        if self.azimuth_deg is not None:
            a0, a1 = self.azimuth_deg
            if not a0 < a1 <= a0 + 360:
                raise ValueError("azimuth_deg must be [a0, a1] with a0 < a1 <= a0 + 360")
        if self.height_m is not None and not 0 <= self.height_m[0] < self.height_m[1]:
            raise ValueError("height_m must be [h0, h1] with 0 <= h0 < h1")
        if self.faces is not None and (not self.faces or len(set(self.faces)) != len(self.faces)):
            raise ValueError("faces must list each face once")
        return self


class JointSpec(Strict):
    """A horizontal joint between precast segments (dark straight line)."""

    height_m: Annotated[float, Field(ge=0)]
    width_mm: PositiveFloat


MarkKind = Literal["paint", "rust", "rain", "cable", "ladder", "bolt", "flange", "moss", "opening"]
"""What a mark stands for: the distractors a real tower or pier shows an inspector's camera."""


class MarkSpec(Strict):
    """A band painted on the surface along ``points`` (the crack's coordinate form), not a crack.

    ``albedo_factor`` multiplies the concrete's albedo under the band (below 1: darker, a
    rust streak, a cable, an opening's shadow; above 1: brighter, white paint, a steel
    flange). The band's edges are soft over half its width, as a crack's are.
    """

    kind: MarkKind
    points: list[list[float | str]] = Field(min_length=2)
    width_mm: float | list[float]
    albedo_factor: PositiveFloat

    @model_validator(mode="after")
    def _well_formed(self) -> MarkSpec:
        _check_point_forms(f"{self.kind} mark", self.points)
        _check_widths(f"{self.kind} mark", self.width_mm, len(self.points))
        return self


class SurfaceSpec(Strict):
    """Appearance of the concrete for the simulator."""

    seed: int = 0
    albedo: Annotated[float, Field(gt=0, le=1)] = 0.55
    joints: list[JointSpec] = Field(default_factory=list)
    stains: Annotated[int, Field(ge=0)] = 0
    """Number of rain stains and efflorescence streaks (about half of each, drawn from ``seed``)."""
    formwork_m: tuple[PositiveFloat, PositiveFloat] | None = (1.0, 2.5)
    """Formwork panel (height, width): faint lines and panel-to-panel tone steps; None for none."""
    sun_azimuth_deg: float | None = None
    """Compass direction of the sun; default drawn from ``seed``."""
    sun_elevation_deg: Annotated[float, Field(ge=0, le=90)] = 35.0
    marks: list[MarkSpec] = Field(default_factory=list)
    """Things on the surface that are not cracks (paint, streaks, cables, bolts, openings): never in the truth."""


def _check_widths(owner: str, widths: float | list[float], n_points: int) -> None:
    """Widths must be positive and, given per point, one per point (``owner`` names the crack)."""
    values = widths if isinstance(widths, list) else [widths]
    if isinstance(widths, list) and len(widths) != n_points:
        raise ValueError(f"{owner}: width_mm has {len(widths)} values for {n_points} points")
    for value in values:
        if not value > 0:
            raise ValueError(f"{owner}: width_mm must be > 0 (got {value})")


def _check_point_forms(owner: str, points: list[list[float | str]]) -> None:
    """Each point is [azimuth_deg, h_m] (round) or [face, u_m, h_m] (box) with a known face name.

    Whether the point lies on the structure needs the structure; the simulator checks that.
    """
    for number, point in enumerate(points, start=1):
        numbers = [v for v in point if not isinstance(v, str)]
        names = [v for v in point if isinstance(v, str)]
        if names and (len(point) != 3 or not isinstance(point[0], str) or len(names) != 1):
            raise ValueError(f"{owner}: point {number} {point}: a box point is [face, u_m, h_m]")
        if names and names[0] not in FACES:
            raise ValueError(f"{owner}: point {number}: unknown face {names[0]!r} (faces: {', '.join(FACES)})")
        if not names and len(numbers) != 2:
            raise ValueError(f"{owner}: point {number} {point}: a round point is [azimuth_deg, h_m]")


class BranchSpec(Strict):
    """A side branch of a crack, in the same surface coordinates; it should start on the main path."""

    points: list[list[float | str]] = Field(min_length=2)
    width_mm: float | list[float]


class CrackSpec(Strict):
    """A true crack: points in surface coordinates, width per point or one for all.

    Between points the crack runs linearly in the surface coordinates (a helix segment on
    a cylinder). ``tortuosity_mm`` adds a seeded meander of that amplitude across the path;
    ``branches`` add side cracks. Both are then part of the truth.
    """

    id: str
    points: list[list[float | str]] = Field(min_length=2)
    width_mm: float | list[float]
    tortuosity_mm: Annotated[float, Field(ge=0)] | None = None
    branches: list[BranchSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _well_formed(self) -> CrackSpec:
        _check_point_forms(f"crack {self.id}", self.points)
        _check_widths(f"crack {self.id}", self.width_mm, len(self.points))
        for number, branch in enumerate(self.branches, start=1):
            _check_point_forms(f"crack {self.id} branch {number}", branch.points)
            _check_widths(f"crack {self.id} branch {number}", branch.width_mm, len(branch.points))
        return self


class SimulationSpec(Strict):
    """Camera and sensor effects of the simulator."""

    gps_sigma_m: Annotated[float, Field(ge=0)] = 0.02
    blur_fraction: Annotated[float, Field(ge=0, le=1)] = 0.0
    """Fraction of each burst's shots with motion blur (rounded per burst)."""
    blur_px: tuple[PositiveFloat, PositiveFloat] = (3.0, 10.0)
    """Range of the motion-blur streak length in pixels at the plan's image size."""
    noise_sigma: Annotated[float, Field(ge=0)] = 0.01
    """Sensor noise, standard deviation in linear intensity (0..1)."""
    distortion_k1: float = 0.0
    vignetting: Annotated[float, Field(ge=0, lt=1)] = 0.2
    """Relative fall-off of brightness at the image corners."""
    exposure_sigma: Annotated[float, Field(ge=0)] = 0.08
    """Shot-to-shot exposure variation, standard deviation of the log gain."""
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 92
    samples_per_pixel: Annotated[int, Field(ge=1)] = 1
    """Sub-pixel samples per pixel (rounded up to a square, stratified) for sharper texture; crack
    coverage is exact at any setting."""
    video_fps: PositiveFloat = 30.0
    video_size_px: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]] = (960, 720)
    seed: int = 0
    """Seed of the sensor effects (noise, exposure, blur, GPS errors)."""


class BoardSpec(Strict):
    """A planar chessboard for calibrating a rig: inner corners across and down, square size."""

    cols: Annotated[int, Field(ge=3)] = 9
    rows: Annotated[int, Field(ge=3)] = 6
    square_mm: PositiveFloat = 25.0


class RigSpec(Strict):
    """A stereo rig looking at one surface point (``towerscan simulate-rig``; CONTRACTS.md, "Rig scenes").

    The left camera's optical axis meets the surface at ``target`` ([face, u_m, h_m] on a box,
    [azimuth_deg, h_m] on a round structure) after ``distance_m``; at ``tilt_deg`` 0 it runs
    along the inward normal, and a positive tilt turns it clockwise seen from above (its heading
    grows, like an azimuth). The right camera sits ``baseline_m`` along the left camera's x axis,
    turned ``toe_in_deg`` towards the left one about the rig's y axis.
    """

    baseline_m: PositiveFloat
    toe_in_deg: Annotated[float, Field(ge=0, lt=45)] = 0.0
    distance_m: PositiveFloat
    tilt_deg: Annotated[float, Field(gt=-80, lt=80)] = 0.0
    camera: CameraField
    target: list[float | str] = Field(min_length=2, max_length=3)
    board: BoardSpec = Field(default_factory=BoardSpec)
    """The chessboard of the calibration pairs (``calibration/``)."""
    board_poses: Annotated[int, Field(ge=15)] = 16
    """How many calibration pairs, each at a random pose seen whole by both cameras."""

    @model_validator(mode="after")
    def _well_formed(self) -> RigSpec:
        _check_point_forms("rig target", [self.target])
        return self


DEFAULT_CAMERA = "seed002_apsc_85mm"
"""The camera of a spec that names none (CONTRACTS.md: every section but ``structure`` is optional)."""


class InspectionSpec(Strict):
    """The whole inspection spec; only ``structure`` is required."""

    structure: StructureSpec
    camera: CameraField = Field(default_factory=lambda: camera_from_preset(DEFAULT_CAMERA))
    """Without one, the seed-002 preset; planning warns (``flightplan.plan_stage``), since it sets the GSD."""
    mission: MissionSpec = Field(default_factory=lambda: MissionSpec(standoff_m=2.0))
    region: RegionSpec = Field(default_factory=RegionSpec)
    surface: SurfaceSpec = Field(default_factory=SurfaceSpec)
    cracks: list[CrackSpec] = Field(default_factory=list)
    simulation: SimulationSpec = Field(default_factory=SimulationSpec)
    rig: RigSpec | None = None
    """A stereo rig for ``simulate-rig``; plans and missions ignore it."""

    @model_validator(mode="after")
    def _consistent(self) -> InspectionSpec:
        round_structure = self.structure.type != "box"
        if round_structure and self.region.faces is not None:
            raise ValueError("region.faces applies to a box; a round structure takes azimuth_deg")
        if not round_structure and self.region.azimuth_deg is not None:
            raise ValueError("region.azimuth_deg applies to a round structure; a box takes faces")
        if self.region.height_m is not None and self.region.height_m[1] > self.structure.height_m:
            raise ValueError("region.height_m goes above the structure's height_m")
        return self

    def camera_model(self) -> Camera:
        """The camera of this spec, preset or explicit."""
        return self.camera.to_camera()


def load_inspection_spec(path: Path) -> InspectionSpec:
    """Read and validate an inspection spec YAML; problems are one-line :class:`UserError`s."""
    return load_model(Path(path), InspectionSpec)
