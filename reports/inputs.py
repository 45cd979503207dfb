"""Everything a report reads from a job's workspace, loaded once, with what is missing said in words.

Only ``projection/cracks.json`` is required. Every other input is optional and, when absent,
becomes a line in :attr:`ReportInputs.missing` that the PDF prints, so the reader knows which
sections are thin and why: the job (``job.yaml``: cover fields, structure, images), the plan
(``plan.json``: flight figures, region, planned coverage), ``sfm/stats.json``, ``mesh/`` (a mesh
file and ``stats.json``), ``segmentation/`` (``stats.json``, per-image ``<stem>.features.json``
and ``<stem>.mask.png``), ``projection/stats.json``, the source images, ``review.yaml``, and a
previous inspection's ``cracks.json``.

Nothing here measures anything: the numbers are read as the stages wrote them.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from core.documents import read_document
from core.errors import UserError
from core.workspace import StageName, Workspace
from flightplan.plan import Plan, read_plan
from geometry.specs import BoxSpec, StructureSpec
from geometry.structures import RoundSpec
from reports.rating import WidthClass, unrated_classes, width_classes
from reports.review import Review, load_review
from reports.spec import ReportJob, ReportSpec

CRACKS_SCHEMA = "towerscan.cracks/1"
_REQUIRED_CRACK_KEYS = ("id", "length_mm", "max_width_mm", "mean_width_mm", "polyline_m", "widths_mm",
                        "location", "orientation")
_STATS_SCHEMAS = {StageName.SFM: "towerscan.sfm-stats/1", StageName.MESH: "towerscan.mesh-stats/1"}
MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl", ".glb")
"""Mesh files looked for in ``mesh/`` (``mesh.<suffix>`` first, then any, in this order)."""
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")

log = logging.getLogger("towerscan.report")

CrackEditor = Callable[[dict[str, Any], Any, Any], dict[str, Any]]
"""Applies a review's edits (merges, splits) to a cracks document: ``(cracks_doc, review_spec, structure)``
→ the edited document. The pipeline passes projection's; reports measure nothing themselves. :func:`load_inputs`
passes a spec with one edit at a time, so that an error (a :class:`UserError` ``review.yaml: <edit>: <problem>``)
gets the edit's line."""


def read_cracks(path: Path) -> dict[str, Any]:
    """Read and check a ``towerscan.cracks/1`` document; crack ids become strings.

    The checks are the ones the report depends on (fields present, one width per polyline
    point, unique ids); a file that fails one is a :class:`UserError` naming the crack.
    """
    doc = read_document(path, CRACKS_SCHEMA, "cracks")
    if not isinstance(doc.get("cracks"), list):
        raise UserError(f"{path}: 'cracks' must be a list")
    seen: set[str] = set()
    cracks = []
    for number, crack in enumerate(doc["cracks"], start=1):
        missing = [key for key in _REQUIRED_CRACK_KEYS if key not in crack]
        name = f"crack {crack.get('id', number)!s}"
        if missing:
            raise UserError(f"{path}: {name}: missing {', '.join(missing)}")
        crack = {**crack, "id": str(crack["id"])}
        if crack["id"] in seen:
            raise UserError(f"{path}: {name}: duplicate id")
        seen.add(crack["id"])
        for part in [crack, *crack.get("branches", [])]:
            if len(part["polyline_m"]) < 2 or len(part["widths_mm"]) != len(part["polyline_m"]):
                raise UserError(f"{path}: {name}: needs >= 2 polyline points and one width per point "
                                f"(has {len(part['polyline_m'])} points, {len(part['widths_mm'])} widths)")
        cracks.append(crack)
    return {**doc, "cracks": cracks}


def _read_stats(path: Path, schema: str | None) -> dict[str, Any]:
    return read_document(path, schema, "stats")


def find_mesh(mesh_dir: Path) -> Path | None:
    """The mesh file of the ``mesh`` stage: ``mesh.ply`` (or another suffix), else the first mesh file."""
    if not mesh_dir.is_dir():
        return None
    for suffix in MESH_SUFFIXES:
        if (mesh_dir / f"mesh{suffix}").is_file():
            return mesh_dir / f"mesh{suffix}"
    for suffix in MESH_SUFFIXES:
        found = sorted(mesh_dir.glob(f"*{suffix}"))
        if found:
            return found[0]
    return None


@dataclass
class ReportInputs:
    """The loaded inputs of one report."""

    workspace: Workspace
    cracks_path: Path
    cracks_doc: dict[str, Any]
    review: Review
    job: ReportJob | None = None
    plan: Plan | None = None
    sfm_stats: dict[str, Any] | None = None
    mesh_stats: dict[str, Any] | None = None
    segmentation_stats: dict[str, Any] | None = None
    projection_stats: dict[str, Any] | None = None
    mesh_path: Path | None = None
    previous: dict[str, Any] | None = None
    previous_path: Path | None = None
    missing: list[str] = field(default_factory=list)
    changed_under_review: list[dict[str, Any]] = field(default_factory=list)
    """Cracks ``review.yaml`` names (a decision, note, class or edit) whose geometry changed beyond the id
    tolerance at the projection run that kept their id: the review was made on the cracks.json that run
    replaced, so its word on them is applied but flagged (:func:`changed_under_review`)."""

    @property
    def report_spec(self) -> ReportSpec:
        """The job's ``report:`` section (defaults without a job)."""
        return self.job.report if self.job is not None else ReportSpec()

    @property
    def gsd_mm(self) -> float | None:
        """The GSD the cracks were measured at (cracks.json, else the plan)."""
        gsd = self.cracks_doc.get("gsd_mm")
        if gsd is None and self.plan is not None:
            gsd = self.plan.derived.gsd_mm
        return None if gsd is None else float(gsd)

    @property
    def width_floor_mm(self) -> float | None:
        """The narrowest width the job's width method resolves at its GSD (cracks.json; else the GSD)."""
        floor = self.cracks_doc.get("width_floor_mm")
        return float(floor) if floor is not None else self.gsd_mm

    @property
    def metric(self) -> bool:
        """False when the sfm stage says its georegistration is not metric (unknown: as metric)."""
        geo = (self.sfm_stats or {}).get("georegistration") or {}
        return bool(geo.get("metric", True))

    @property
    def rating_classes(self) -> list[WidthClass]:
        """The job's width classes; the one unrated class where the model is not metric."""
        return width_classes(self.report_spec.width_classes_mm) if self.metric else unrated_classes()

    @property
    def origin(self) -> dict[str, float] | None:
        """The geodetic origin of the ENU frame: cracks.json's, else the structure's reference."""
        origin = self.cracks_doc.get("origin")
        if origin is None and self.structure is not None and self.structure.reference is not None:
            origin = self.structure.reference.model_dump(exclude_none=True)
        return origin

    @cached_property
    def structure(self) -> RoundSpec | BoxSpec | None:
        """The structure's shape: the job's, else the plan's."""
        if self.job is not None and self.job.structure is not None:
            return self.job.structure
        if self.plan is not None:
            try:
                return TypeAdapter(StructureSpec).validate_python(self.plan.structure)
            except ValidationError:
                return None
        return None

    @property
    def all_cracks(self) -> list[dict[str, Any]]:
        """Every crack of cracks.json, rejected ones included."""
        return self.cracks_doc["cracks"]

    @property
    def cracks(self) -> list[dict[str, Any]]:
        """The cracks the report shows: all but those the review rejected; a crack the inspector classed is a
        copy with ``review_class``, the class number :func:`reports.rating.crack_class` takes."""
        shown = []
        for crack in self.all_cracks:
            if self.review.is_rejected(crack["id"]):
                continue
            reviewed = self.review.reviewed_class(crack["id"])
            shown.append(crack if reviewed is None else {**crack, "review_class": reviewed[0]})
        return shown

    @property
    def rejected(self) -> list[tuple[dict[str, Any], str | None]]:
        """Rejected cracks with the reviewer's reason."""
        return [(c, self.review.spec.rejected[c["id"]]) for c in self.all_cracks if self.review.is_rejected(c["id"])]

    @property
    def segmentation_dir(self) -> Path:
        """Where the per-image ``<stem>.features.json`` and ``<stem>.mask.png`` are."""
        return self.workspace.stage_dir(StageName.SEGMENTATION)

    @cached_property
    def image_index(self) -> dict[str, Path]:
        """Source images by file name and by stem: the job's image folders, then ``frames/``."""
        roots = list(self.job.image_dirs) if self.job is not None else []
        roots.append(self.workspace.stage_dir(StageName.FRAMES))
        index: dict[str, Path] = {}
        for root in roots:
            if not root.is_dir():
                continue
            for path in sorted(root.rglob("*")):
                if path.suffix.lower() in IMAGE_SUFFIXES and path.is_file():
                    index.setdefault(path.name, path)
                    index.setdefault(path.stem, path)
        return index

    def image_path(self, name: str) -> Path | None:
        """The source image called ``name`` (a file name or a stem), if it is at hand."""
        return self.image_index.get(name) or self.image_index.get(Path(name).stem)

    def features_path(self, image: str) -> Path | None:
        """The ``towerscan.features/1`` file of an image, if segmentation wrote one."""
        path = self.segmentation_dir / f"{Path(image).stem}.features.json"
        return path if path.is_file() else None

    def features(self, image: str) -> dict[str, Any] | None:
        """The ``towerscan.features/1`` document of an image, if segmentation wrote one."""
        path = self.features_path(image)
        return None if path is None else read_document(path, what="features")

    def mask_path(self, image: str) -> Path | None:
        """The crack mask of an image, if segmentation wrote one."""
        path = self.segmentation_dir / f"{Path(image).stem}.mask.png"
        return path if path.is_file() else None

    @cached_property
    def inspection_date(self) -> str | None:
        """The date of the flight: the first ``time_utc`` of the job's flight log, if there is one."""
        if self.job is None or self.job.flight_log is None:
            return None
        try:
            with open(self.job.flight_log, encoding="utf-8", newline="") as handle:
                first = next(csv.DictReader(handle), None)
        except OSError:
            return None
        return (first or {}).get("time_utc", "")[:10] or None


def default_plan(workspace: Workspace) -> Path | None:
    """The flight plan a report reads when its options name none: ``plan.json`` or ``plan/plan.json``."""
    for candidate in (workspace.root / "plan.json", workspace.root / "plan" / "plan.json"):
        if candidate.is_file():
            return candidate
    return None


def _edited(cracks_doc: dict[str, Any], review: Review, structure: RoundSpec | BoxSpec | None,
            edit_cracks: CrackEditor | None) -> dict[str, Any]:
    """``cracks_doc`` with the review's edits applied, one at a time so that an error names its edit's line."""
    if not review.spec.edits:
        return cracks_doc
    if edit_cracks is None:
        raise UserError(f"{review.where('edits')}: edits: this report is made without projection's crack editor, "
                        f"which measures merges and splits; make it with 'towerscan report'")
    for number, edit in enumerate(review.spec.edits):
        try:
            cracks_doc = edit_cracks(cracks_doc, review.spec.model_copy(update={"edits": [edit]}), structure)
        except UserError as err:  # "review.yaml: <edit>: <problem>": the file's name becomes its path and line
            problem = str(err).removeprefix(f"{review.path.name}: ") if review.path else str(err)
            raise UserError(f"{review.where('edits', number)}: edits: {problem}") from err
    return cracks_doc


ID_KEPT_FROM_RERUN = "rerun"
"""``id_match.source`` of a crack whose id was kept from the cracks.json its projection run replaced
(``projection.ids.RERUN``)."""


def changed_under_review(cracks: list[dict[str, Any]], review: Review) -> list[dict[str, Any]]:
    """The cracks (as projection wrote them, before the review's edits) that the review names and whose geometry
    changed since the cracks.json it was made on (``id_match.geometry_changed`` from a rerun)."""
    named = {crack_id for edit in review.spec.edits for crack_id in edit.ids}
    named |= set(review.spec.notes) | set(review.spec.classes)
    return [crack for crack in cracks
            if (crack.get("id_match") or {}).get("source") == ID_KEPT_FROM_RERUN
            and crack["id_match"].get("geometry_changed")
            and (review.decision(crack["id"]) is not None or crack["id"] in named)]


def _check_classes(review: Review, count: int) -> None:
    """The inspector's classes must be classes of the job (1 to ``count``)."""
    for crack_id, reviewed in review.spec.classes.items():
        if reviewed.number > count:
            raise UserError(f"{review.where('classes', crack_id)}: classes: {crack_id}: class {reviewed.number} "
                            f"is not one of the job's classes (1 to {count})")


def load_inputs(workspace_dir: Path, job: ReportJob | None = None, plan_path: Path | None = None,
                previous_path: Path | None = None, edit_cracks: CrackEditor | None = None) -> ReportInputs:
    """Load a workspace's report inputs.

    ``job``: what the job says (the pipeline reads the workspace's ``job.yaml`` for it; None: no job);
    ``plan_path`` defaults to ``plan.json`` or ``plan/plan.json`` in the workspace; ``previous_path``
    to the job's ``report.previous``. ``edit_cracks`` applies ``review.yaml``'s merges and splits to
    cracks.json (:attr:`ReportInputs.cracks_doc` is the edited document) before its other ids are checked
    against the edited ids; a review with edits needs it.
    """
    workspace = Workspace(Path(workspace_dir))
    cracks_path = workspace.cracks_json
    if not cracks_path.is_file():
        raise UserError(f"{cracks_path}: not found; run the projection stage first")
    cracks_doc = read_cracks(cracks_path)
    missing: list[str] = []

    if job is None:
        missing.append("job.yaml: no job file; site, inspector and client are blank and the default width "
                       "classes apply")

    review_path = workspace.review_yaml
    review = load_review(review_path) if review_path.is_file() else Review()

    inputs = ReportInputs(workspace=workspace, cracks_path=cracks_path, cracks_doc=cracks_doc, review=review,
                          job=job, missing=missing)
    plan_path = plan_path or default_plan(workspace)
    if plan_path is not None:
        inputs.plan = read_plan(plan_path)
    else:
        missing.append("plan.json: no flight plan; flight figures and planned coverage are not shown")
    inputs.changed_under_review = changed_under_review(cracks_doc["cracks"], review)
    for crack in inputs.changed_under_review:
        log.warning("report: review.yaml: %s: the crack's geometry changed since the review (overlap %.0f %%, "
                    "length %+.0f mm); its review is applied, check it again", crack["id"],
                    100.0 * float(crack["id_match"]["overlap"]), float(crack["id_match"]["length_change_mm"]))
    inputs.cracks_doc = _edited(cracks_doc, review, inputs.structure, edit_cracks)
    review.check_ids({c["id"] for c in inputs.all_cracks})
    _check_classes(review, len(inputs.report_spec.width_classes_mm) + 1)

    for stage in (StageName.SFM, StageName.MESH, StageName.SEGMENTATION, StageName.PROJECTION):
        path = workspace.stage(stage).stats
        if path.is_file():
            setattr(inputs, f"{stage}_stats", _read_stats(path, _STATS_SCHEMAS.get(stage)))
        else:
            missing.append(f"{stage}/stats.json: not found; its figures are missing from Method and quality")
    inputs.mesh_path = find_mesh(workspace.stage_dir(StageName.MESH))
    if inputs.mesh_path is None:
        missing.append("mesh/: no mesh file; the 3D views and model.glb show the cracks only")
    named = sorted({name for crack in inputs.cracks for name in crack.get("images", [])})
    if named and not any(inputs.image_path(name) for name in named):
        missing.append("images: none of the cracks' images is at hand (job image folders, frames/); detail "
                       "blocks have no image crops")
    if named and not any(inputs.features_path(name) for name in named):
        missing.append("segmentation/: no <stem>.features.json for the cracks' images; crops show no skeleton")

    previous_path = previous_path or inputs.report_spec.previous
    if previous_path is not None:
        inputs.previous = read_cracks(Path(previous_path))
        inputs.previous_path = Path(previous_path)
    if inputs.origin is None:
        missing.append("geodetic origin: neither cracks.json nor the structure has one; cracks.geojson is not "
                       "written")
    if inputs.structure is None:
        missing.append("structure: not in the job or the plan; the map is unrolled by azimuth about the origin")
    for line in missing:
        log.info("report: %s", line)
    return inputs
