"""One review of one workspace: what the page shows and every decision it makes, written to ``review.yaml``.

Everything is read anew for each request (cracks.json, the job, review.yaml), so the page shows the
files as they are, also when the inspector edits ``review.yaml`` by hand beside it. Each change
is checked in full before it is written (an edit that cannot be applied, or a decision on an
unknown crack, writes nothing) and written atomically, so ``review.yaml`` is always one the report
reads. One lock serialises the changes and the report, which the page may ask for together.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from core.atomic import write_text_atomic
from core.errors import UserError
from core.workspace import StageName, Workspace
from pipeline.commands import report_workspace, review_inputs
from projection.edits import apply_review_edits
from reports.details import crop, position_along_mm
from reports.inputs import ReportInputs, read_cracks
from reports.rating import WidthClass, crack_class
from reports.review import DECISIONS, ReviewSpec, dump_review, with_decision, with_edit

SUMMARY_KEYS = ("length_mm", "max_width_mm", "mean_width_mm", "width_uncertainty_mm", "confidence", "images",
                "below_resolution", "location", "orientation")
"""The measurements of a crack that the list shows, as cracks.json has them."""


class BadRequest(ValueError):
    """A request the review cannot take: the one-line reason goes back with HTTP 400."""


class NotFound(LookupError):
    """A crack id, image or file the workspace does not have (HTTP 404)."""


class ReviewSession:
    """The review of the workspace at ``workspace_dir`` (it needs ``projection/cracks.json``)."""

    def __init__(self, workspace_dir: Path) -> None:
        self.workspace = Workspace(Path(workspace_dir))
        if not self.workspace.cracks_json.is_file():
            raise UserError(f"{self.workspace.cracks_json}: not found; run the projection stage first")
        self.lock = threading.Lock()
        review_inputs(self.workspace.root)  # a review.yaml or job the report cannot read fails here, at start

    def inputs(self) -> ReportInputs:
        """The report's inputs as they stand, the review's edits applied."""
        return review_inputs(self.workspace.root)

    # -- reading ------------------------------------------------------------------------------------------

    def _summary(self, inputs: ReportInputs, classes: list[WidthClass], crack: dict[str, Any]) -> dict[str, Any]:
        review = inputs.review
        computed = crack_class(crack, classes, inputs.gsd_mm)
        reviewed = review.reviewed_class(crack["id"])
        number = reviewed[0] if reviewed is not None else computed.number
        decision, note = review.decision(crack["id"]), review.note(crack["id"])
        state = None
        if decision is not None or note is not None or reviewed is not None:
            state = {"decision": decision, "note": note, "class": reviewed[0] if reviewed else None,
                     "class_reason": reviewed[1] if reviewed else None}
        return {"id": crack["id"], "class": number, "computed_class": computed.number,
                **{key: crack[key] for key in SUMMARY_KEYS if key in crack},
                "polyline_m": crack["polyline_m"], "branches": [b["polyline_m"] for b in crack.get("branches", [])],
                "merged_from": crack.get("merged_from"), "split_from": crack.get("split_from"), "review": state}

    def cracks(self) -> dict[str, Any]:
        """``GET /api/cracks``: every crack (rejected ones too, with their decision), and the width classes."""
        inputs = self.inputs()
        classes = inputs.rating_classes
        return {"workspace": str(self.workspace.root), "metric": inputs.metric, "gsd_mm": inputs.gsd_mm,
                "classes": [{"number": c.number, "label": c.label, "name": c.name, "colour": c.colour}
                            for c in classes],
                "reviewer": inputs.review.spec.reviewer,
                "cracks": [self._summary(inputs, classes, crack) for crack in inputs.all_cracks]}

    def _crack(self, inputs: ReportInputs, crack_id: str) -> dict[str, Any]:
        for crack in inputs.all_cracks:
            if crack["id"] == crack_id:
                return crack
        raise NotFound(f"no crack {crack_id!r} in {self.workspace.cracks_json}")

    def crack(self, crack_id: str) -> dict[str, Any]:
        """``GET /api/cracks/<id>``: one crack's summary, its width profile and a crop per image that found it."""
        inputs = self.inputs()
        crack = self._crack(inputs, crack_id)
        images = list(crack.get("images", []))
        profile = {"s_mm": np.round(position_along_mm(crack), 2).tolist(), "width_mm": list(crack["widths_mm"])}
        return {**self._summary(inputs, inputs.rating_classes, crack), "profile": profile,
                "crops": [{"image": image, "url": f"/api/cracks/{crack_id}/crops/{number}.jpg",
                           "available": inputs.image_path(image) is not None}
                          for number, image in enumerate(images)]}

    def crop(self, crack_id: str, number: int) -> bytes:
        """The JPEG crop of the crack's ``number``-th image, its detection overlaid."""
        inputs = self.inputs()
        crack = self._crack(inputs, crack_id)
        images = crack.get("images", [])
        if not 0 <= number < len(images):
            raise NotFound(f"crack {crack_id} has {len(images)} image(s), no crop {number}")
        made = crop(inputs, crack, images[number])
        if made is None:
            raise NotFound(f"image {images[number]} of crack {crack_id} is not at hand")
        return made[0]

    # -- changing -----------------------------------------------------------------------------------------

    def _write(self, spec: ReviewSpec) -> None:
        write_text_atomic(self.workspace.review_yaml, dump_review(spec))

    def decide(self, crack_id: str, body: Any) -> dict[str, Any]:
        """``POST /api/review/<id>``: ``{decision: accept | reject | unsure | null, note?, class?, reason?}``."""
        fields = _object(body, required=("decision",), optional=("note", "class", "reason"))
        decision, note = fields["decision"], fields.get("note")
        if decision is not None and decision not in DECISIONS:
            raise BadRequest(f"decision must be one of {', '.join(DECISIONS)} or null, not {decision!r}")
        if note is not None and not isinstance(note, str):
            raise BadRequest("note must be a string")
        reason = fields.get("reason")
        if reason is not None and not isinstance(reason, str):
            raise BadRequest("reason must be a string")
        with self.lock:
            inputs = self.inputs()
            self._crack(inputs, crack_id)
            classes = inputs.rating_classes
            number = fields.get("class")
            numbers = [c.number for c in classes]
            if number is not None and (isinstance(number, bool) or number not in numbers):
                raise BadRequest(f"class must be one of {', '.join(map(str, numbers))}, not {number!r}")
            if number is not None and not (reason or "").strip():
                raise BadRequest("a changed class needs its reason")
            spec = with_decision(inputs.review.spec, crack_id, decision, note or None, number, reason)
            self._write(spec)
        return self.crack(crack_id)

    def _edited(self, inputs: ReportInputs, edit: dict[str, Any]) -> ReviewSpec:
        """The review with ``edit`` appended (decisions on cracks it removes dropped: the pieces are new cracks
        to review), checked by applying every edit to cracks.json."""
        edited = with_edit(inputs.review.spec, edit)
        try:
            apply_review_edits(read_cracks(self.workspace.cracks_json), edited, inputs.structure)
        except UserError as err:
            raise BadRequest(str(err).splitlines()[0]) from err
        return edited

    def merge(self, body: Any) -> dict[str, Any]:
        """``POST /api/merge``: ``{ids: [a, b]}`` become one crack (id ``a``)."""
        ids = _object(body, required=("ids",))["ids"]
        if not (isinstance(ids, list) and len(ids) == 2 and all(isinstance(i, str) for i in ids)
                and ids[0] != ids[1]):
            raise BadRequest("ids must be two different crack ids")
        with self.lock:
            inputs = self.inputs()
            for crack_id in ids:
                self._crack(inputs, crack_id)
            self._write(self._edited(inputs, {"merge": list(ids)}))
        return self.cracks()

    def split(self, body: Any) -> dict[str, Any]:
        """``POST /api/split``: ``{id, at_m: [x, y, z]}`` (ENU metres, a point on the crack) makes two cracks."""
        fields = _object(body, required=("id", "at_m"))
        crack_id, at_m = fields["id"], fields["at_m"]
        if not isinstance(crack_id, str):
            raise BadRequest("id must be a crack id")
        if not (isinstance(at_m, list) and len(at_m) == 3 and all(isinstance(v, int | float) and
                                                                  not isinstance(v, bool) for v in at_m)):
            raise BadRequest("at_m must be [x, y, z] in metres")
        with self.lock:
            inputs = self.inputs()
            self._crack(inputs, crack_id)
            self._write(self._edited(inputs, {"split": crack_id, "at_m": [float(v) for v in at_m]}))
        return self.cracks()

    def make_report(self) -> dict[str, Any]:
        """``POST /api/report``: the report stage again, with the review as it stands."""
        with self.lock:
            written = report_workspace(self.workspace.root)
        names = [path.name for path in written]
        return {"written": names, "pdf": "/report/report.pdf" if "report.pdf" in names else None}

    def report_file(self, name: str) -> Path:
        """A file of ``WORK/report/`` by name (the PDF, the GLB, the exports)."""
        path = file_inside(self.workspace.stage_dir(StageName.REPORT), name)
        if path is None:
            raise NotFound(f"report/{name}: not found; make the report first")
        return path


def file_inside(root: Path, relative: str) -> Path | None:
    """``root / relative`` if that is a file inside ``root`` (no ``..`` or link escapes), else None."""
    path = (root / relative).resolve()
    return path if path.is_relative_to(root.resolve()) and path.is_file() else None


def _object(body: Any, required: tuple[str, ...] = (), optional: tuple[str, ...] = ()) -> dict[str, Any]:
    """The request's JSON object, with exactly the keys allowed."""
    if not isinstance(body, dict):
        raise BadRequest("the body must be a JSON object")
    missing = [key for key in required if key not in body]
    if missing:
        raise BadRequest(f"missing {', '.join(missing)}")
    unknown = sorted(set(body) - set(required) - set(optional))
    if unknown:
        raise BadRequest(f"unknown key {unknown[0]!r}")
    return body
