"""The plan: waypoints and derived figures, and its file ``plan.json`` (schema towerscan.plan/1)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from core.atomic import write_json_atomic
from core.documents import read_document
from core.errors import UserError
from geometry.camera import Camera, camera_from_dict

PLAN_SCHEMA = "towerscan.plan/1"

WaypointKind = Literal["stop", "corner", "transit"]


@dataclass
class Waypoint:
    """One point of the route in ENU metres (and WGS84 once georeferenced).

    ``shots`` is 0 for a transit point (a detour or an arc leg); ``battery`` numbers the
    mission (1-based) that flies it; ``target`` is the surface point the camera looks at.
    """

    id: int
    x: float
    y: float
    z: float
    heading_deg: float
    gimbal_pitch_deg: float
    shots: int
    kind: WaypointKind = "stop"
    column: int | None = None
    row: int | None = None
    battery: int = 1
    target: list[float] | None = None
    lat: float | None = None
    lon: float | None = None
    alt_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form, without the geodetic fields when the plan has no reference."""
        return {key: value for key, value in asdict(self).items() if value is not None}


@dataclass(kw_only=True)
class DerivedFigures:
    """The figures the planner derived (``plan.json``'s ``derived``): distance, resolution, coverage, route."""

    standoff_m: float
    gsd_mm: float
    """Ground sample distance across the image at the standoff, mm/px (the design value; the flight's
    own is measured by the stages from the reconstruction)."""
    gsd_y_mm: float | None = None
    footprint_m: list[float]
    overlap: dict[str, float] = field(default_factory=dict)
    """Planned and achieved horizontal and vertical overlaps."""
    rotation_step_deg: float | None = None
    rotation_step_flat_deg: float | None = None
    column_spacing: float | None = None
    vertical_step_m: float | None = None
    columns: int = 0
    corner_columns: int = 0
    rows: int = 0
    stops: int
    images: int
    transit_points: int = 0
    path_length_m: float = 0.0
    flight_time_s: float = 0.0
    batteries: int = 1
    battery_plan: list[dict[str, Any]] = field(default_factory=list)
    max_alt_agl_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> DerivedFigures:
        """From ``plan.json``: keys this version does not know are ignored (a newer planner's)."""
        known = {f.name for f in fields(cls)}
        return cls(**{key: value for key, value in values.items() if key in known})


@dataclass
class Plan:
    """A planned mission: the inputs echoed, the derived figures, and the route."""

    structure: dict[str, Any]
    camera: Camera
    derived: DerivedFigures
    waypoints: list[Waypoint]
    mission: dict[str, Any] = field(default_factory=dict)
    region: dict[str, Any] = field(default_factory=dict)
    home_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    warnings: list[str] = field(default_factory=list)

    @property
    def reference(self) -> dict[str, float] | None:
        """The structure's geodetic reference (lat, lon, alt_m), if the spec gave one."""
        return self.structure.get("reference")

    def battery_waypoints(self, battery: int) -> list[Waypoint]:
        """The waypoints flown on mission number ``battery``."""
        return [wp for wp in self.waypoints if wp.battery == battery]

    def to_dict(self) -> dict[str, Any]:
        """The ``plan.json`` document."""
        return {
            "schema": PLAN_SCHEMA,
            "structure": self.structure,
            "camera": self.camera.to_dict(),
            "mission": self.mission,
            "region": self.region,
            "home_m": self.home_m,
            "derived": self.derived.to_dict(),
            "warnings": self.warnings,
            "waypoints": [wp.to_dict() for wp in self.waypoints],
        }


def write_plan(plan: Plan, path: Path) -> Path:
    """Write ``plan.json`` atomically."""
    return write_json_atomic(path, plan.to_dict())


def read_plan(path: Path) -> Plan:
    """Read a ``plan.json`` written by :func:`write_plan`; a wrong file is a :class:`UserError`."""
    doc = read_document(path, PLAN_SCHEMA, "plan")
    try:
        waypoints = [Waypoint(**wp) for wp in doc["waypoints"]]
        return Plan(
            structure=doc["structure"],
            camera=camera_from_dict(doc["camera"]),
            derived=DerivedFigures.from_dict(doc["derived"]),
            waypoints=waypoints,
            mission=doc.get("mission", {}),
            region=doc.get("region", {}),
            home_m=doc.get("home_m", [0.0, 0.0, 0.0]),
            warnings=doc.get("warnings", []),
        )
    except (KeyError, TypeError) as err:
        raise UserError(f"{path}: malformed plan: {err}") from err
