"""Litchi Mission Hub CSV, split into numbered files past Litchi's 99-waypoint limit.

Header and codes as Litchi Mission Hub exports them (checked against the exported samples of
JoeKae/litchi_wp, ``tests/waypoint/waypoints.csv`` and ``src/litchi_wp/enums.py``, and the
column notes of litchiutilities.com/docs/litchiCsv.php): ``altitude(m)`` is above the take-off
point when ``altitudemode`` is 0 (1 would follow terrain data); ``heading(deg)`` in 0..360 is
honoured only with the mission's Heading Mode "Custom", reached turning as ``rotationdir``
says (0 clockwise, 1 anticlockwise); ``gimbalmode`` 2 interpolates to
``gimbalpitchangle``; action types -1 none, 0 stay for (ms), 1 take photo; ``speed(m/s)`` 0
would mean "cruising speed"; POI and photo intervals unused (0 / -1).

The CSV holds only waypoint parameters: after importing, set the mission's Heading Mode to
Custom, Path Mode to Straight Lines and Finish Action to None in the Hub (litchiutilities).

Per shooting waypoint: stay ``hover_s``, then take photo and stay ``shot_interval_s`` for each
shot (the last stay is dropped: the next leg waits for the photo anyway). Litchi has 15 action
slots; a burst that does not fit even without the stays between shots is a :class:`UserError`.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from itertools import pairwise
from pathlib import Path

from core.atomic import write_text_atomic
from core.errors import UserError
from flightplan.export.common import (
    battery_numbers,
    height_above_takeoff_m,
    home_geodetic,
    mission_parameters,
    require_geodetic,
    require_reference,
)
from flightplan.plan import Plan, Waypoint

log = logging.getLogger(__name__)

MAX_WAYPOINTS = 99
ACTION_SLOTS = 15
NO_ACTION, STAY_FOR, TAKE_PHOTO = -1, 0, 1
ALTITUDE_ABOVE_TAKEOFF = 0
CLOCKWISE, ANTICLOCKWISE = 0, 1
GIMBAL_INTERPOLATE = 2

HEADER = [
    "latitude", "longitude", "altitude(m)", "heading(deg)", "curvesize(m)", "rotationdir", "gimbalmode",
    "gimbalpitchangle",
    *[name for slot in range(1, ACTION_SLOTS + 1) for name in (f"actiontype{slot}", f"actionparam{slot}")],
    "altitudemode", "speed(m/s)", "poi_latitude", "poi_longitude", "poi_altitude(m)", "poi_altitudemode",
    "photo_timeinterval", "photo_distinterval",
]


def shot_actions(shots: int, hover_s: float, interval_s: float) -> tuple[list[tuple[int, int]], list[str]]:
    """(action type, param) pairs for one stop, and a warning when the interval stays had to go.

    Raises :class:`UserError` when even stay + one photo per shot exceeds the 15 slots.
    """
    if shots <= 0:
        return [], []
    settle = [(STAY_FOR, round(hover_s * 1000))] if hover_s > 0 else []
    stay = [(STAY_FOR, round(interval_s * 1000))] if interval_s > 0 else []
    photos: list[tuple[int, int]] = []
    for shot in range(shots):
        photos += (stay if shot else []) + [(TAKE_PHOTO, 0)]
    full = settle + photos
    if len(full) <= ACTION_SLOTS:
        return full, []
    bare = settle + [(TAKE_PHOTO, 0)] * shots
    if len(bare) <= ACTION_SLOTS:
        return bare, [f"Litchi: a burst of {shots} with {interval_s} s stays needs {len(full)} of "
                      f"{ACTION_SLOTS} action slots; the stays between shots were dropped"]
    raise UserError(f"mission.burst: {shots} shots per stop do not fit Litchi's {ACTION_SLOTS} action slots "
                    f"(at most {ACTION_SLOTS - len(settle)})")


def litchi_warnings(plan: Plan) -> list[str]:
    """What the Litchi files of ``plan`` cannot say exactly (burst stays dropped, a lone waypoint)."""
    _, hover_s, _, interval_s = mission_parameters(plan)
    warnings: list[str] = []
    for shots in sorted({wp.shots for wp in plan.waypoints}):
        warnings += shot_actions(shots, hover_s, interval_s)[1]
    missions = {"mission.csv": plan.waypoints}
    if len(batteries := battery_numbers(plan)) > 1:
        missions |= {f"mission_b{number}.csv": plan.battery_waypoints(number) for number in batteries}
    warnings += [f"Litchi: a mission needs at least 2 waypoints; {name} has 1"
                 for name, waypoints in missions.items() if len(waypoints) == 1]
    return warnings


def rotation_directions(waypoints: list[Waypoint]) -> list[int]:
    """Litchi ``rotationdir`` per waypoint: 0 clockwise, 1 anticlockwise, whichever turn is shorter.

    Litchi turns the way this column says to reach the waypoint's heading; always clockwise would
    make a 10 deg turn to the left a 350 deg spin next to the structure.
    """
    directions = [CLOCKWISE]
    for previous, wp in pairwise(waypoints):
        turn = (float(wp.heading_deg) - float(previous.heading_deg)) % 360.0
        directions.append(ANTICLOCKWISE if turn > 180.0 else CLOCKWISE)
    return directions


def _row(wp: Waypoint, home_alt: float, speed: float, actions: list[tuple[int, int]], rotation: int) -> list[str]:
    slots = actions + [(NO_ACTION, 0)] * (ACTION_SLOTS - len(actions))
    return [
        f"{wp.lat:.9f}", f"{wp.lon:.9f}", f"{height_above_takeoff_m(wp, home_alt):.3f}",
        f"{float(wp.heading_deg) % 360.0:.3f}", "0", str(rotation), str(GIMBAL_INTERPOLATE),
        f"{round(float(wp.gimbal_pitch_deg), 3) + 0.0:.3f}",
        *[str(value) for action in slots for value in action],
        str(ALTITUDE_ABOVE_TAKEOFF), f"{speed:.2f}", "0", "0", "0", "0", "-1", "-1",
    ]


def chunks(count: int, limit: int = MAX_WAYPOINTS) -> list[range]:
    """Index ranges of at most ``limit`` items, as even as possible (no 1-waypoint tail mission)."""
    parts = max(1, math.ceil(count / limit))
    bounds = [round(i * count / parts) for i in range(parts + 1)]
    return [range(bounds[i], bounds[i + 1]) for i in range(parts)]


def litchi_csv_texts(plan: Plan, waypoints: list[Waypoint] | None = None) -> list[str]:
    """The CSV text of each Litchi mission (one per chunk of at most 99 waypoints)."""
    waypoints = list(plan.waypoints if waypoints is None else waypoints)
    require_reference(plan, "mission.csv")
    require_geodetic(waypoints, "mission.csv")
    home_alt = home_geodetic(plan)[2]
    speed, hover_s, _, interval_s = mission_parameters(plan)
    rotations = rotation_directions(waypoints)
    texts = []
    for part in chunks(len(waypoints)):
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(HEADER)
        for index in part:
            wp = waypoints[index]
            writer.writerow(_row(wp, home_alt, speed, shot_actions(wp.shots, hover_s, interval_s)[0],
                                 rotations[index]))
        texts.append(buffer.getvalue())
    return texts


def write_litchi_csv(plan: Plan, path: Path, waypoints: list[Waypoint] | None = None,
                     log_warnings: bool = True) -> list[Path]:
    """Write ``path`` (e.g. ``mission.csv``), or ``mission_01.csv``, ``mission_02.csv``… past 99 waypoints.

    Numbered or single files of the same stem left by an earlier run are removed, so the
    folder never mixes two plans. Returns the paths written.
    """
    path = Path(path)
    require_reference(plan, path)
    texts = litchi_csv_texts(plan, waypoints)
    if len(texts) == 1:
        targets = [path]
    else:
        targets = [path.with_name(f"{path.stem}_{number:02d}{path.suffix}") for number in range(1, len(texts) + 1)]
    written = [write_text_atomic(target, text) for target, text in zip(targets, texts, strict=True)]
    stale = re.compile(re.escape(path.stem) + r"(_\d{2})?" + re.escape(path.suffix))
    for old in path.parent.glob(f"{path.stem}*{path.suffix}"):
        if stale.fullmatch(old.name) and old not in written:
            old.unlink()
    if log_warnings:
        for warning in litchi_warnings(plan):
            log.warning("%s", warning)
    return written
