"""``make_plan``: from an inspection spec to the route and its derived figures."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from core.errors import UserError
from flightplan.clearance import Obstacle, blocked_legs, obstacles_for, repair_leg, violated
from flightplan.plan import DerivedFigures, Plan, Waypoint
from flightplan.routes import Grid, Stop, box_grid, round_grid
from flightplan.spec import InspectionSpec, MissionSpec
from flightplan.timing import (
    Battery,
    battery_time_s,
    split_batteries,
    stop_work_s,
    total_time_s,
    usable_endurance_s,
)
from geometry import imaging
from geometry.camera import Camera
from geometry.geodesy import enu_to_wgs84
from geometry.specs import BoxSpec


def resolve_standoff_m(camera: Camera, mission: MissionSpec) -> float:
    """The standoff: given, or the one that resolves the thinnest crack with the coarser pixel axis."""
    if mission.standoff_m is not None:
        return mission.standoff_m
    assert mission.min_crack_width_mm is not None and mission.pixels_across_crack is not None
    return min(
        imaging.standoff_for_crack_m(mission.min_crack_width_mm, mission.pixels_across_crack,
                                      camera.pitch_x_mm, camera.focal_mm),
        imaging.standoff_for_crack_m(mission.min_crack_width_mm, mission.pixels_across_crack,
                                      camera.pitch_y_mm, camera.focal_y_mm or camera.focal_mm),
    )


def _drop_stops_in_keep_outs(stops: list[Stop], obstacles: list[Obstacle]) -> tuple[list[Stop], int]:
    keep_outs = [ob for ob in obstacles if ob.keep_out is not None]
    kept = [stop for stop in stops if not violated(keep_outs, stop.position[None, :])]
    return kept, len(stops) - len(kept)


def _raise_low_stops(stops: list[Stop], min_alt_m: float) -> tuple[list[Stop], int]:
    """Lift stops below the minimum flying height and tilt the gimbal down onto the same target."""
    lifted = []
    for stop in stops:
        if stop.position[2] >= min_alt_m:
            lifted.append(stop)
            continue
        position = np.array([stop.position[0], stop.position[1], min_alt_m])
        horizontal = float(np.hypot(*(stop.target[:2] - position[:2])))
        pitch = -float(np.degrees(np.arctan2(min_alt_m - stop.target[2], horizontal)))
        lifted.append(replace(stop, position=position, gimbal_pitch_deg=pitch))
    return lifted, sum(1 for stop in stops if stop.position[2] < min_alt_m)


def _access_path(home: np.ndarray, target: np.ndarray, obstacles: list[Obstacle]) -> list[np.ndarray]:
    """Points flown from take-off to ``target`` (excluding both): over home at its height, then detours."""
    above = np.array([home[0], home[1], target[2]])
    if np.linalg.norm(above - target) <= 0.01:
        return []
    return [above, *repair_leg(above, target, obstacles)]


def _path_length_m(home: np.ndarray, points_then_target: list[np.ndarray]) -> float:
    """Length of the polyline home -> points (the access path and its target)."""
    polyline = np.array([home, *points_then_target])
    return float(np.linalg.norm(np.diff(polyline, axis=0), axis=1).sum())


def _with_access_legs(waypoints: list[Waypoint], batteries: list[Battery], home: np.ndarray,
                      obstacles: list[Obstacle], mission: MissionSpec) -> tuple[list[Waypoint], list[Battery]]:
    """Start each battery with a climb over the take-off point and a clear leg to its first stop.

    A UAV flies straight from where it is to the first waypoint of a mission; for a battery
    that starts on the far side of the tower that line would cross the structure, so the
    mission begins directly above home at the first stop's height, with detour points.
    Numbers the waypoints afresh and recomputes each battery's time on the final route.
    """
    route: list[Waypoint] = []
    timed: list[Battery] = []
    for battery in batteries:
        share = waypoints[battery.first:battery.last + 1]
        first = share[0]
        access = _access_path(home, np.array([first.x, first.y, first.z]), obstacles)
        start = len(route)
        for point in access:
            route.append(Waypoint(id=0, x=float(point[0]), y=float(point[1]), z=float(point[2]),
                                  heading_deg=first.heading_deg, gimbal_pitch_deg=first.gimbal_pitch_deg, shots=0,
                                  kind="transit"))
        route.extend(share)
        for wp in route[start:]:
            wp.battery = battery.number
        positions = np.array([[wp.x, wp.y, wp.z] for wp in route[start:]])
        work = [stop_work_s(wp.shots, mission.hover_s, mission.shot_interval_s) for wp in route[start:]]
        time_s, distance = battery_time_s(positions, work, home, mission.speed_m_s)
        timed.append(Battery(battery.number, start, len(route) - 1, time_s, distance))
    for number, wp in enumerate(route, start=1):
        wp.id = number
    return route, timed


def _route(stops: list[Stop], obstacles: list[Obstacle], burst: int) -> list[Waypoint]:
    """Waypoints in flight order, with transit points wherever a straight leg is not clear."""
    waypoints: list[Waypoint] = []
    positions = np.array([stop.position for stop in stops])
    blocked = blocked_legs(obstacles, positions[:-1], positions[1:]) if len(stops) > 1 else np.zeros(0, bool)
    previous: Stop | None = None
    for index, stop in enumerate(stops):
        if previous is not None and blocked[index - 1]:
            for point in repair_leg(previous.position, stop.position, obstacles):
                waypoints.append(Waypoint(id=len(waypoints) + 1, x=float(point[0]), y=float(point[1]),
                                          z=float(point[2]), heading_deg=float(stop.heading_deg),
                                          gimbal_pitch_deg=float(stop.gimbal_pitch_deg), shots=0, kind="transit"))
        x, y, z = (float(v) for v in stop.position)
        waypoints.append(Waypoint(id=len(waypoints) + 1, x=x, y=y, z=z, heading_deg=float(round(stop.heading_deg, 6)),
                                  gimbal_pitch_deg=float(round(stop.gimbal_pitch_deg, 6)), shots=burst,
                                  kind=stop.kind, column=stop.column, row=stop.row,
                                  target=[round(float(v), 6) for v in stop.target]))
        previous = stop
    return waypoints


def _flyable_route(grid: Grid, obstacles: list, mission: MissionSpec, source: str,
                   warnings: list[str]) -> tuple[list[Waypoint], float]:
    """The grid's stops outside the keep-outs, raised to the floor, routed; checked against the ceiling.
    Returns the waypoints and the route's highest point (m above ground); what was changed is warned."""
    stops, dropped = _drop_stops_in_keep_outs(grid.stops, obstacles)
    if dropped:
        warnings.append(f"{dropped} stops fall inside keep-out volumes and were dropped: "
                        "the surface behind them is not covered")
    if not stops:
        raise UserError(f"{source}: every stop of the mission lies inside a keep-out volume")
    stops, raised = _raise_low_stops(stops, mission.min_alt_agl_m)
    if raised:
        warnings.append(f"{raised} stops raised to min_alt_agl_m = {mission.min_alt_agl_m} m, "
                        "the gimbal tilted down onto their targets")
    try:
        waypoints = _route(stops, obstacles, mission.burst)
    except ValueError as err:
        raise UserError(f"{source}: {err}") from err
    top = max(wp.z for wp in waypoints)
    if top > mission.max_alt_agl_m:
        message = (f"the route reaches {top:.1f} m above ground, over the ceiling max_alt_agl_m = "
                   f"{mission.max_alt_agl_m} m")
        if not mission.allow_above_ceiling:
            raise UserError(f"{source}: mission.max_alt_agl_m: {message} (set allow_above_ceiling: true "
                            "only with the authority's permission)")
        warnings.append(message)
    return waypoints, top


def _batteries(waypoints: list[Waypoint], home: np.ndarray, obstacles: list, mission: MissionSpec, source: str,
               warnings: list[str]) -> tuple[list[Waypoint], list]:
    """The route split into missions of one battery each, with the legs from and to home."""
    positions = np.array([[wp.x, wp.y, wp.z] for wp in waypoints])
    work = [stop_work_s(wp.shots, mission.hover_s, mission.shot_interval_s) for wp in waypoints]
    usable = usable_endurance_s(mission.battery_min, mission.battery_reserve)
    try:
        batteries = split_batteries(positions, work, home, mission.speed_m_s, usable,
                                    access_m=lambda point: _path_length_m(
                                        home, [*_access_path(home, point, obstacles), point]))
    except ValueError as err:
        raise UserError(f"{source}: mission.battery_min: {err}") from err
    try:
        waypoints, batteries = _with_access_legs(waypoints, batteries, home, obstacles, mission)
    except ValueError as err:
        raise UserError(f"{source}: mission.home_m: {err}") from err
    if usable is not None and any(b.flight_time_s > usable for b in batteries):
        warnings.append("a detour around the structure makes a battery exceed its usable endurance")
    return waypoints, batteries


def _georeference(waypoints: list[Waypoint], reference: dict[str, float]) -> None:
    """Give every waypoint its WGS84 position (lat, lon, ellipsoidal alt_m)."""
    geodetic = enu_to_wgs84(reference, np.array([[wp.x, wp.y, wp.z] for wp in waypoints]))
    for wp, (lat, lon, alt) in zip(waypoints, geodetic, strict=True):
        wp.lat, wp.lon, wp.alt_m = float(lat), float(lon), float(alt)


def _derived_figures(camera: Camera, mission: MissionSpec, grid: Grid, standoff: float, waypoints: list[Waypoint],
                     batteries: list, top: float) -> DerivedFigures:
    """The plan's figures: resolution, footprint, overlaps, steps, counts, route length and time."""
    shooting = [wp for wp in waypoints if wp.shots > 0]
    return DerivedFigures(
        standoff_m=standoff,
        gsd_mm=imaging.gsd_mm(camera.pitch_x_mm, standoff, camera.focal_mm),
        gsd_y_mm=imaging.gsd_mm(camera.pitch_y_mm, standoff, camera.focal_y_mm or camera.focal_mm),
        footprint_m=list(camera.footprint_m(standoff)),
        overlap={"horizontal": mission.overlap, "vertical": mission.vertical_overlap,
                 "horizontal_achieved": grid.horizontal_overlap_achieved,
                 "vertical_achieved": grid.vertical_overlap_achieved},
        rotation_step_deg=grid.rotation_step_deg,
        rotation_step_flat_deg=grid.rotation_step_flat_deg,
        column_spacing=grid.column_spacing,
        vertical_step_m=grid.row_spacing_m,
        columns=grid.columns,
        corner_columns=grid.corner_columns,
        rows=grid.rows,
        stops=len(shooting),
        images=len(shooting) * mission.burst,
        transit_points=len(waypoints) - len(shooting),
        path_length_m=float(sum(b.distance_m for b in batteries)),
        flight_time_s=total_time_s(batteries),
        batteries=len(batteries),
        battery_plan=[{"battery": b.number, "waypoints": b.last - b.first + 1, "flight_time_s": b.flight_time_s}
                      for b in batteries],
        max_alt_agl_m=top,
    )


def make_plan(spec: InspectionSpec, source: str = "spec") -> Plan:
    """Plan the mission of ``spec``; a plan that cannot be flown is a :class:`UserError`.

    ``source`` (the spec's file name) prefixes every message.
    """
    camera = spec.camera_model()
    mission = spec.mission
    standoff = resolve_standoff_m(camera, mission)
    if standoff < mission.min_standoff_m:
        raise UserError(f"{source}: mission.standoff_m: {standoff:.3f} m is under the safe minimum "
                        f"min_standoff_m = {mission.min_standoff_m} m")
    structure = spec.structure
    grid: Grid = (box_grid if isinstance(structure, BoxSpec) else round_grid)(
        structure, camera, mission, spec.region, standoff)
    warnings: list[str] = []
    obstacles = obstacles_for(structure, structure.keep_out, mission.min_standoff_m)
    waypoints, top = _flyable_route(grid, obstacles, mission, source, warnings)
    home = np.array([*(mission.home_m or (waypoints[0].x, waypoints[0].y)), 0.0])
    waypoints, batteries = _batteries(waypoints, home, obstacles, mission, source, warnings)
    if structure.reference is not None:
        _georeference(waypoints, structure.reference.model_dump(exclude_none=True))
    derived = _derived_figures(camera, mission, grid, standoff, waypoints, batteries, top)
    return Plan(
        structure=structure.model_dump(mode="json", exclude_none=True),
        camera=camera,
        derived=derived,
        waypoints=waypoints,
        mission=mission.model_dump(mode="json", exclude_none=True) | {"standoff_m": standoff},
        region=spec.region.model_dump(mode="json", exclude_none=True),
        home_m=home.tolist(),
        warnings=warnings,
    )
