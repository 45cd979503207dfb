"""Keyframes for video and dense sequences: ORB tracking against the reference keyframe.

Seed 003 (Eq. 1) keeps ORB-SLAM3's monocular insertion rule: a frame becomes a
keyframe when enough frames have passed since the last one (``min_interval``; or
``max_interval`` regardless), it still tracks at least ``min_tracked`` points, and it
tracks fewer than ``ratio`` x the points the reference keyframe had, i.e. the view has
moved on. Without ORB-SLAM's map the "tracked points" here are ORB matches to the
reference keyframe that pass a RANSAC fundamental-matrix test, and the reference
count is what the keyframe tracked into its next frame. A parallax test is added
(the median image motion of the tracked points), so a hover with a shaky gimbal, whose
ratio drops without any baseline, is not a keyframe. When tracking falls below
``min_tracked`` the previous frame, which still tracked, is inserted so the chain of
keyframes stays connected (the seed's 1.71 % registration of uniform frames is what a
broken chain costs). Every decision is returned with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

TRACK_SIDE_PX = 640
"""Frames are tracked at this longer side: ORB at full 4K is slow and no more decisive."""


class KeyframeOptions(BaseModel):
    """The insertion thresholds (seed 003 / ORB-SLAM3 names in the comments; ``stages.frames.keyframes``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_interval: Annotated[int, Field(ge=1)] = 3
    """Frames since the last keyframe before another may be inserted (ORB-SLAM3 mMinFrames)."""
    max_interval: Annotated[int, Field(ge=2)] = 60
    """Frames after which a keyframe is inserted whatever the tracking says (mMaxFrames)."""
    ratio: Annotated[float, Field(gt=0, lt=1)] = 0.6
    """Insert when tracked < ratio x the reference keyframe's tracked points (thRefRatio)."""
    min_tracked: Annotated[int, Field(ge=8)] = 60
    """Fewer tracked points than this is a tracking failure (ORB-SLAM3 uses 15 map-point inliers)."""
    min_parallax: Annotated[float, Field(ge=0)] = 0.04
    """Median image motion of the tracked points, as a fraction of the image diagonal."""
    features: Annotated[int, Field(ge=100)] = 1500
    """ORB features per tracked frame."""


@dataclass(frozen=True)
class Decision:
    """What was decided for a frame and why."""

    frame: int
    keyframe: bool
    reason: str
    tracked: int
    ratio: float
    parallax: float


@dataclass
class _Reference:
    frame: int
    points: np.ndarray
    descriptors: np.ndarray
    tracked: int | None = None


class KeyframeSelector:
    """Feed frames in order with :meth:`add`; the decisions accumulate in :attr:`decisions`.

    A decision about frame *i* can be revised once: when frame *i+1* loses tracking,
    frame *i* becomes the keyframe ("kept to stay connected").
    """

    def __init__(self, options: KeyframeOptions | None = None) -> None:
        self.options = options or KeyframeOptions()
        self._orb = cv2.ORB_create(nfeatures=self.options.features)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._reference: _Reference | None = None
        self._previous: tuple[int, np.ndarray, np.ndarray] | None = None
        self.decisions: list[Decision] = []

    @property
    def keyframes(self) -> list[int]:
        """Frame numbers chosen so far."""
        return [d.frame for d in self.decisions if d.keyframe]

    def _features(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        factor = TRACK_SIDE_PX / max(gray.shape[:2])
        small = cv2.resize(gray, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA) if factor < 1 else gray
        keypoints, descriptors = self._orb.detectAndCompute(small, None)
        scale = 1.0 / factor if factor < 1 else 1.0
        points = np.array([k.pt for k in keypoints], dtype=np.float32).reshape(-1, 2) * scale
        return points, descriptors if descriptors is not None else np.zeros((0, 32), np.uint8)

    def _track(self, reference: _Reference, points: np.ndarray, descriptors: np.ndarray) -> tuple[int, float]:
        """(inlier matches to the reference keyframe, median motion of those matches in pixels)."""
        if len(reference.descriptors) < 8 or len(descriptors) < 8:
            return 0, 0.0
        pairs = self._matcher.knnMatch(reference.descriptors, descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < 8:
            return len(good), 0.0
        a = reference.points[[m.queryIdx for m in good]]
        b = points[[m.trainIdx for m in good]]
        _, mask = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, 1.5, 0.999)
        inliers = mask.ravel().astype(bool) if mask is not None else np.zeros(len(good), bool)
        if not inliers.any():
            return 0, 0.0
        return int(inliers.sum()), float(np.median(np.linalg.norm(a[inliers] - b[inliers], axis=1)))

    def _insert(self, frame: int, points: np.ndarray, descriptors: np.ndarray) -> None:
        self._reference = _Reference(frame, points, descriptors)

    def add(self, frame: int, gray: np.ndarray) -> Decision:
        """Decide about one frame (8-bit grey) and return the decision."""
        points, descriptors = self._features(gray)
        diagonal = float(np.hypot(*gray.shape[:2]))
        if self._reference is None:
            self._insert(frame, points, descriptors)
            decision = Decision(frame, True, "first frame", len(points), 1.0, 0.0)
        else:
            decision = self._decide(frame, points, descriptors, diagonal)
        self.decisions.append(decision)
        self._previous = (frame, points, descriptors)
        return decision

    def _decide(self, frame: int, points: np.ndarray, descriptors: np.ndarray, diagonal: float) -> Decision:
        o = self.options
        reference = self._reference
        assert reference is not None
        tracked, motion = self._track(reference, points, descriptors)
        if reference.tracked is None:
            reference.tracked = max(tracked, 1)
        ratio = tracked / reference.tracked
        parallax = motion / diagonal
        interval = frame - reference.frame
        numbers = f"tracked {tracked}, ratio {ratio:.2f}, parallax {parallax:.3f}"
        if tracked < o.min_tracked and self._previous is not None and self._previous[0] != reference.frame:
            # Lost: promote the previous frame (it still tracked) and judge this one against it.
            prev_frame, prev_points, prev_desc = self._previous
            self.decisions[-1] = Decision(prev_frame, True, "kept to stay connected: the next frame tracked only "
                                          f"{tracked} < {o.min_tracked} points", self.decisions[-1].tracked,
                                          self.decisions[-1].ratio, self.decisions[-1].parallax)
            self._insert(prev_frame, prev_points, prev_desc)
            return self._decide(frame, points, descriptors, diagonal)
        if tracked < o.min_tracked:
            self._insert(frame, points, descriptors)
            return Decision(frame, True, f"tracking lost ({numbers}): new reference", tracked, ratio, parallax)
        if interval >= o.max_interval:
            self._insert(frame, points, descriptors)
            return Decision(frame, True, f"max interval {o.max_interval} reached ({numbers})", tracked, ratio,
                            parallax)
        if interval < o.min_interval:
            return Decision(frame, False, f"interval {interval} < min {o.min_interval}", tracked, ratio, parallax)
        if ratio >= o.ratio:
            return Decision(frame, False, f"ratio {ratio:.2f} >= {o.ratio} ({numbers})", tracked, ratio, parallax)
        if parallax < o.min_parallax:
            return Decision(frame, False, f"parallax {parallax:.3f} < {o.min_parallax} ({numbers})", tracked,
                            ratio, parallax)
        self._insert(frame, points, descriptors)
        return Decision(frame, True, f"ratio {ratio:.2f} < {o.ratio} and parallax {parallax:.3f} >= "
                        f"{o.min_parallax} ({numbers})", tracked, ratio, parallax)
