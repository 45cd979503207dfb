"""The structure and the camera as a spec gives them (CONTRACTS.md): pydantic models, strict.

A structure is a cylinder, a frustum or a box pier with its geodetic reference and keep-out
volumes; a camera is given by its numbers or by a preset name. The inspection spec, the job
and every stage read them.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BeforeValidator, Field, model_validator

from core.models import Strict
from geometry.camera import PRESETS, Camera

PositiveFloat = Annotated[float, Field(gt=0)]
Fraction = Annotated[float, Field(ge=0, lt=1)]


class Reference(Strict):
    """Geodetic position of the structure's base centre (WGS84, ellipsoidal height)."""

    lat: Annotated[float, Field(ge=-90, le=90)]
    lon: Annotated[float, Field(ge=-180, le=180)]
    alt_m: float
    geoid_height_m: float | None = None
    """EGM96 undulation N at the site (AMSL = ellipsoidal - N); needed only for QGC's home altitude."""


class KeepOut(Strict):
    """A volume no route may enter: a vertical cylinder centred on ``centre_m`` (``height_m``
    tall, half above and half below the centre) or a sphere (nacelle, blade sweep)."""

    type: Literal["cylinder", "sphere"]
    centre_m: tuple[float, float, float]
    radius_m: PositiveFloat
    height_m: PositiveFloat | None = None

    @model_validator(mode="after")
    def _cylinder_needs_height(self) -> KeepOut:
        if self.type == "cylinder" and self.height_m is None:
            raise ValueError("a cylinder keep-out needs height_m")
        return self


class _StructureBase(Strict):
    height_m: PositiveFloat
    reference: Reference | None = None
    keep_out: list[KeepOut] = Field(default_factory=list)


class CylinderSpec(_StructureBase):
    """A round tower section of constant radius."""

    type: Literal["cylinder"]
    base_radius_m: PositiveFloat


class FrustumSpec(_StructureBase):
    """A tapered round tower: radius linear in height from base to top."""

    type: Literal["frustum"]
    base_radius_m: PositiveFloat
    top_radius_m: PositiveFloat


class BoxSpec(_StructureBase):
    """A rectangular pier: ``width_m`` along x (east), ``depth_m`` along y (north), then rotated
    clockwise seen from above by ``rotation_deg``."""

    type: Literal["box"]
    width_m: PositiveFloat
    depth_m: PositiveFloat
    rotation_deg: float = 0.0


def camera_from_preset(value: object) -> object:
    """A preset name stands for that camera's numbers; anything else is validated as given."""
    if not isinstance(value, str):
        return value
    if value not in PRESETS:
        raise ValueError(f"unknown camera preset {value!r} (presets: {', '.join(PRESETS)})")
    camera = PRESETS[value]
    fields = {key: getattr(camera, key) for key in ("sensor_width_mm", "sensor_height_mm", "width_px",
                                                    "height_px", "focal_mm", "name")}
    return CameraSpec(**fields)


StructureSpec = Annotated[CylinderSpec | FrustumSpec | BoxSpec, Field(discriminator="type")]


class CameraSpec(Strict):
    """A camera given by its numbers (a preset name is accepted in its place)."""

    sensor_width_mm: PositiveFloat
    sensor_height_mm: PositiveFloat
    width_px: Annotated[int, Field(gt=0)]
    height_px: Annotated[int, Field(gt=0)]
    focal_mm: PositiveFloat
    focal_y_mm: PositiveFloat | None = None
    name: str = "custom"

    def to_camera(self) -> Camera:
        """The :class:`Camera` these numbers describe."""
        return Camera(**self.model_dump())


CameraField = Annotated[CameraSpec, BeforeValidator(camera_from_preset)]
"""A camera given by its numbers or by a preset name (``geometry.camera.PRESETS``)."""
