"""Pure imaging geometry: GSD, standoff, footprint, rotation and vertical steps, cone pitch.

No I/O here, so every formula is tested exactly (tests/test_geometry.py) against an
independent numeric check (ray-circle intersection, sampled footprints).
"""

from __future__ import annotations

import math


def gsd_mm(pitch_mm: float, distance_m: float, focal_mm: float) -> float:
    """Ground sample distance at ``distance_m`` from the lens, mm per pixel.

    Seed 002 sizes the detectable crack with the thin-lens similarity; for a lens
    focused far beyond its focal length the image distance tends to f, and the
    similar triangles object/image give the pinhole form
    ``GSD = pixel pitch x distance / focal length`` (all in mm).
    """
    return pitch_mm * distance_m * 1000.0 / focal_mm


def standoff_for_gsd_m(target_gsd_mm: float, pitch_mm: float, focal_mm: float) -> float:
    """The distance at which one pixel spans ``target_gsd_mm`` (inverse of :func:`gsd_mm`)."""
    return target_gsd_mm * focal_mm / pitch_mm / 1000.0


def standoff_for_crack_m(min_crack_width_mm: float, pixels_across_crack: float,
                         pitch_mm: float, focal_mm: float) -> float:
    """The standoff that puts ``pixels_across_crack`` pixels across the thinnest crack (seed 002).

    The required GSD is the crack width divided by the pixel count across it.
    """
    return standoff_for_gsd_m(min_crack_width_mm / pixels_across_crack, pitch_mm, focal_mm)


def footprint_m(sensor_mm: float, distance_m: float, focal_mm: float) -> float:
    """Extent of the image on a plane normal to the optical axis: sensor x distance / focal."""
    return sensor_mm * distance_m / focal_mm


def circle_coverage_half_angle_rad(radius_m: float, standoff_m: float, half_fov_rad: float) -> float:
    """Central angle from the optical axis to the edge of the image on a circular section.

    A camera at distance D = R + standoff from the axis looks at the axis; its edge ray
    leaves at ``half_fov`` from the optical axis. Along the ray, the first intersection
    with the circle of radius R is at t = D cos(a) - sqrt(R^2 - D^2 sin^2(a)) (the
    nearer root of |C + t u|^2 = R^2). The hit point (t sin a, D - t cos a) subtends
    the central angle atan2(t sin a, D - t cos a). Where the ray passes beyond the
    silhouette the visible arc ends at the tangent point, acos(R / D).
    """
    distance = radius_m + standoff_m
    sin_a, cos_a = math.sin(half_fov_rad), math.cos(half_fov_rad)
    discriminant = radius_m**2 - (distance * sin_a) ** 2
    if discriminant <= 0:
        return math.acos(radius_m / distance)
    t = distance * cos_a - math.sqrt(discriminant)
    return math.atan2(t * sin_a, distance - t * cos_a)


def rotation_step_deg(radius_m: float, standoff_m: float, half_fov_rad: float, overlap: float) -> float:
    """Circumferential step between columns so adjacent images share ``overlap`` of their arc.

    Each image covers the arc 2 theta (theta from :func:`circle_coverage_half_angle_rad`);
    adjacent images overlap by ``overlap`` of it when their centres are (1 - overlap) 2 theta
    apart. Seed 002 Table 1: R = 1.75 m, 2 m standoff, 23.5 mm / 85 mm, 50 % -> 9.19 deg.
    """
    theta = circle_coverage_half_angle_rad(radius_m, standoff_m, half_fov_rad)
    return math.degrees((1.0 - overlap) * 2.0 * theta)


def flat_rotation_step_deg(footprint_width_m: float, radius_m: float, overlap: float) -> float:
    """The flat approximation: the footprint laid along the arc, (1 - overlap) w / R radians.

    It ignores that the surface curves away from the image plane, so it under-estimates
    the arc an image covers (9.05 deg instead of 9.19 deg for seed 002's numbers).
    """
    return math.degrees((1.0 - overlap) * footprint_width_m / radius_m)


def vertical_step_m(footprint_height_m: float, overlap: float) -> float:
    """Vertical step between rows on a vertical (or conical, along its generator) surface."""
    return (1.0 - overlap) * footprint_height_m


def cone_half_angle_rad(base_radius_m: float, top_radius_m: float, height_m: float) -> float:
    """Angle between a frustum's generator and the vertical (positive when it tapers upwards)."""
    return math.atan2(base_radius_m - top_radius_m, height_m)


def normal_gimbal_pitch_deg(cone_half_angle: float) -> float:
    """Gimbal pitch that keeps the optical axis on the surface normal of a frustum.

    The outward normal of a surface leaning inwards by beta points up by beta, so a camera
    on that normal looks down by beta: pitch = -beta (0 horizontal, negative down).
    """
    return -math.degrees(cone_half_angle)


def circumferential_radius_of_curvature_m(section_radius_m: float, cone_half_angle: float) -> float:
    """Radius of curvature of a cone across its generator, seen along the surface normal.

    By Meusnier's theorem the normal curvature along the horizontal circle is
    cos(beta) / r, so a camera looking along the normal sees a circle of radius
    r / cos(beta): the exact circle formula applies with that radius.
    """
    return section_radius_m / math.cos(cone_half_angle)


def count_steps(span: float, step: float) -> int:
    """Stops needed to put a stop at both ends of ``span`` with spacing at most ``step``."""
    if span <= 0:
        return 1
    # The tolerance keeps exact multiples (e.g. 1.2 m / 0.6 m) from gaining a stop to rounding.
    return math.ceil(span / step - 1e-9) + 1
