"""Camera models: the pinhole numbers every plan and the simulator rely on, and named presets."""

from __future__ import annotations

import math
from dataclasses import dataclass

from geometry.imaging import footprint_m


@dataclass(frozen=True)
class Camera:
    """A pinhole camera described by its sensor, its pixel grid and its focal length.

    ``focal_y_mm`` differs from ``focal_mm`` only for non-square pixels expressed as
    an anamorphic focal length; the pixel pitch is always sensor size / pixels.
    """

    sensor_width_mm: float
    sensor_height_mm: float
    width_px: int
    height_px: int
    focal_mm: float
    focal_y_mm: float | None = None
    name: str = "custom"

    @property
    def pitch_x_mm(self) -> float:
        """Horizontal pixel pitch on the sensor, mm."""
        return self.sensor_width_mm / self.width_px

    @property
    def pitch_y_mm(self) -> float:
        """Vertical pixel pitch on the sensor, mm."""
        return self.sensor_height_mm / self.height_px

    @property
    def fx_px(self) -> float:
        """Focal length in horizontal pixels (COLMAP ``fx``)."""
        return self.focal_mm / self.pitch_x_mm

    @property
    def fy_px(self) -> float:
        """Focal length in vertical pixels (COLMAP ``fy``)."""
        return (self.focal_y_mm or self.focal_mm) / self.pitch_y_mm

    @property
    def half_fov_x_rad(self) -> float:
        """Half the horizontal field of view: atan(half sensor width / focal length)."""
        return math.atan(self.sensor_width_mm / 2.0 / self.focal_mm)

    @property
    def half_fov_y_rad(self) -> float:
        """Half the vertical field of view."""
        return math.atan(self.sensor_height_mm / 2.0 / (self.focal_y_mm or self.focal_mm))

    def footprint_m(self, distance_m: float) -> tuple[float, float]:
        """(width, height) of the image on a plane ``distance_m`` away, normal to the optical axis (m)."""
        return (footprint_m(self.sensor_width_mm, distance_m, self.focal_mm),
                footprint_m(self.sensor_height_mm, distance_m, self.focal_y_mm or self.focal_mm))

    def to_dict(self) -> dict[str, float | int | str]:
        """The fields written into ``plan.json`` (and read back by :func:`camera_from_dict`)."""
        out: dict[str, float | int | str] = {
            "name": self.name,
            "sensor_width_mm": self.sensor_width_mm,
            "sensor_height_mm": self.sensor_height_mm,
            "width_px": self.width_px,
            "height_px": self.height_px,
            "focal_mm": self.focal_mm,
            "fx_px": self.fx_px,
            "fy_px": self.fy_px,
        }
        if self.focal_y_mm is not None:
            out["focal_y_mm"] = self.focal_y_mm
        return out


def camera_from_dict(values: dict) -> Camera:
    """Rebuild a :class:`Camera` from :meth:`Camera.to_dict` output (``plan.json``)."""
    return Camera(
        sensor_width_mm=float(values["sensor_width_mm"]),
        sensor_height_mm=float(values["sensor_height_mm"]),
        width_px=int(values["width_px"]),
        height_px=int(values["height_px"]),
        focal_mm=float(values["focal_mm"]),
        focal_y_mm=values.get("focal_y_mm"),
        name=str(values.get("name", "custom")),
    )


# Presets. Sources: seed 002 Table 1 (APS-C body with an 85 mm prime); DJI's published
# Mavic 3 / 3E wide camera (4/3 CMOS 17.3 x 13.0 mm, 5280 x 3956, 24 mm equivalent,
# i.e. 24 / 1.953 = 12.29 mm); seed 000 Table 1 (Microvision MV-EM120M, 1280 x 960,
# 3.75 um pixels, with the 16 mm BT-118C1620MP5 lens).
PRESETS: dict[str, Camera] = {
    "seed002_apsc_85mm": Camera(23.5, 15.6, 5456, 3632, 85.0, name="seed002_apsc_85mm"),
    "dji_mavic3": Camera(17.3, 13.0, 5280, 3956, 12.29, name="dji_mavic3"),
    "mv_em120m_16mm": Camera(1280 * 0.00375, 960 * 0.00375, 1280, 960, 16.0, name="mv_em120m_16mm"),
}
