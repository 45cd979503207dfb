"""When and where the drone is: shot times at each stop, and a continuous path for video.

The drone flies straight legs between waypoints at the mission's cruise speed, and at a
stop hovers ``hover_s`` to settle, then fires its burst one ``shot_interval_s`` apart
(the planner's timing model, ``flightplan.timing``). Heading and gimbal pitch turn
linearly over each leg (heading the short way round). Time 0 is the arrival at the
first waypoint; battery swaps are not simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightplan.plan import Plan, Waypoint
from flightplan.timing import stop_work_s


@dataclass(frozen=True)
class Shot:
    """One still: its stable file name, waypoint, shot number in the burst (1-based), time."""

    name: str
    waypoint: Waypoint
    shot: int
    time_s: float


def shot_name(waypoint: Waypoint, shot: int) -> str:
    """``<waypoint id, 4 digits>_<shot in burst, 1-based>.jpg``, e.g. ``0007_2.jpg``: sorts in flight order."""
    return f"{waypoint.id:04d}_{shot}.jpg"


class Timeline:
    """The timed route of a plan."""

    def __init__(self, plan: Plan) -> None:
        mission = plan.mission
        self.speed = float(mission.get("speed_m_s", 2.0))
        self.hover_s = float(mission.get("hover_s", 1.0))
        self.interval_s = float(mission.get("shot_interval_s", 0.7))
        self.waypoints = plan.waypoints
        self.positions = np.array([[wp.x, wp.y, wp.z] for wp in plan.waypoints], dtype=float)
        arrive, clock = [], 0.0
        for index, wp in enumerate(plan.waypoints):
            if index:
                clock += float(np.linalg.norm(self.positions[index] - self.positions[index - 1])) / self.speed
            arrive.append(clock)
            clock += stop_work_s(wp.shots, self.hover_s, self.interval_s)
        self.arrive_s = np.array(arrive)
        self.duration_s = clock

    def shots(self) -> list[Shot]:
        """Every still in flight order."""
        return [Shot(shot_name(wp, j + 1), wp, j + 1, float(t0 + self.hover_s + j * self.interval_s))
                for wp, t0 in zip(self.waypoints, self.arrive_s, strict=True) for j in range(wp.shots)]

    def state_at(self, time_s: float) -> tuple[np.ndarray, float, float, np.ndarray]:
        """(position, heading_deg, gimbal_pitch_deg, velocity m/s) at ``time_s``."""
        i = int(np.clip(np.searchsorted(self.arrive_s, time_s, side="right") - 1, 0, len(self.waypoints) - 1))
        wp = self.waypoints[i]
        leave = self.arrive_s[i] + stop_work_s(wp.shots, self.hover_s, self.interval_s)
        if i + 1 >= len(self.waypoints) or time_s <= leave:
            return self.positions[i], wp.heading_deg, wp.gimbal_pitch_deg, np.zeros(3)
        nxt = self.waypoints[i + 1]
        span = self.arrive_s[i + 1] - leave
        f = float(np.clip((time_s - leave) / span, 0.0, 1.0)) if span > 0 else 1.0
        turn = (nxt.heading_deg - wp.heading_deg + 180.0) % 360.0 - 180.0
        velocity = (self.positions[i + 1] - self.positions[i]) / span if span > 0 else np.zeros(3)
        return (self.positions[i] + f * (self.positions[i + 1] - self.positions[i]),
                (wp.heading_deg + f * turn) % 360.0,
                wp.gimbal_pitch_deg + f * (nxt.gimbal_pitch_deg - wp.gimbal_pitch_deg), velocity)

    def frame_times(self, fps: float) -> np.ndarray:
        """Times of the video frames over the whole route."""
        return np.arange(math.floor(self.duration_s * fps) + 1) / fps
