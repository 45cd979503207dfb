"""The job workspace: one folder that owns every path of a job, and its ``manifest.json``.

Layout: ``job.yaml`` (the job as run, input paths made absolute), ``manifest.json``
(per stage: state, input hash, outputs, start, finish, duration, error), ``logs/``,
one folder per stage named after it, and while a stage is unfinished its ``<stage>.partial/``.
Nothing else builds workspace paths by hand.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any

from core.atomic import write_json_atomic
from core.errors import UserError

MANIFEST_SCHEMA = "towerscan.manifest/1"


class StageName(StrEnum):
    """Every stage of the contract, in chain order; each names its folder in the workspace."""

    FRAMES = "frames"
    SFM = "sfm"
    DENSE = "dense"
    MESH = "mesh"
    SEGMENTATION = "segmentation"
    PROJECTION = "projection"
    REPORT = "report"


STAGE_NAMES = tuple(StageName)
"""The stage names in chain order (``stages:`` keys, ``--rerun-from``, ``--until``)."""

# The files stages exchange (CONTRACTS.md): each name once, for the stage that writes it and those that read it.
STATS_JSON = "stats.json"
"""Every stage's statistics (``towerscan.<stage>-stats/1``)."""
SELECTED_CSV = "selected.csv"
"""frames/: the selected frames, their cameras and positions."""
FRAME_IMAGES = "images"
"""frames/: the selected images under their job names."""
SFM_MODEL = "model"
"""sfm/: the georegistered COLMAP binary model."""
CRACKS_JSON = "cracks.json"
"""projection/: the cracks (``towerscan.cracks/1``)."""
REVIEW_YAML = "review.yaml"
"""The workspace's root: the inspector's decisions on the cracks."""


@dataclass(frozen=True)
class StageFiles:
    """The folder of one stage and the files in it that others read."""

    root: Path

    @property
    def stats(self) -> Path:
        """``stats.json``."""
        return self.root / STATS_JSON

    def read_stats(self) -> dict[str, Any]:
        """``stats.json`` as written (empty when the stage wrote none)."""
        return json.loads(self.stats.read_text(encoding="utf-8")) if self.stats.is_file() else {}


def utc_now() -> str:
    """The current time as ISO 8601 UTC, to the second."""
    return datetime.now(UTC).replace(microsecond=0).isoformat()


@dataclass(frozen=True)
class Workspace:
    """Paths of one job's workspace folder."""

    root: Path

    @property
    def job_yaml(self) -> Path:
        """The job as run."""
        return self.root / "job.yaml"

    @property
    def manifest_path(self) -> Path:
        """Per-stage state of the job."""
        return self.root / "manifest.json"

    @property
    def logs_dir(self) -> Path:
        """Log files, one per stage run plus the job's own."""
        return self.root / "logs"

    def stage_dir(self, stage: str) -> Path:
        """The output folder of ``stage``."""
        return self.root / stage

    def partial_dir(self, stage: str) -> Path:
        """``<stage>.partial/``: the items a run of ``stage`` finished before it was killed (``core.partial``).

        Beside the stage's folder, not in it: the runner replaces that folder whole when the stage succeeds,
        and removes only hidden temporaries when a run starts, so this area outlives a kill."""
        return self.root / f"{stage}.partial"

    def stage(self, stage: str) -> StageFiles:
        """The folder of ``stage`` and its files."""
        return StageFiles(self.stage_dir(stage))

    @property
    def cracks_json(self) -> Path:
        """``projection/cracks.json``."""
        return self.stage_dir(StageName.PROJECTION) / CRACKS_JSON

    @property
    def review_yaml(self) -> Path:
        """``review.yaml``: the inspector's review, read by the report."""
        return self.root / REVIEW_YAML

    def create(self) -> Workspace:
        """Make the folder and its ``logs/``; a file in the way is a :class:`UserError`."""
        if self.root.exists() and not self.root.is_dir():
            raise UserError(f"{self.root}: workspace path exists and is not a folder")
        self.logs_dir.mkdir(parents=True, exist_ok=True)
        return self

    def load_manifest(self) -> dict[str, Any]:
        """The manifest, or a fresh one when the job has not run yet."""
        if not self.manifest_path.exists():
            return {"schema": MANIFEST_SCHEMA, "stages": {}}
        try:
            manifest = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except ValueError as err:
            raise UserError(f"{self.manifest_path}: unreadable manifest ({err}); remove it to start over") from err
        if not isinstance(manifest, dict) or manifest.get("schema") != MANIFEST_SCHEMA:
            raise UserError(f"{self.manifest_path}: not a towerscan manifest")
        return manifest

    def save_manifest(self, manifest: dict[str, Any]) -> Path:
        """Write the manifest atomically (it is rewritten after every stage transition)."""
        return write_json_atomic(self.manifest_path, manifest)
