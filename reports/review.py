"""The inspector's review, ``review.yaml`` in the workspace: corrects a report without rerunning anything.

```yaml
reviewer: A. Inspector
date: 2024-06-03
edits:                    # applied first, in order; each names the ids as they stand at that step
  - merge: [C0004, C0005] # one crack, with the first id; it lists merged_from
  - split: C0006          # two cracks, C0006.1 and C0006.2, at the polyline point nearest at_m
    at_m: [1.20, -3.40, 25.10]
rejected:                 # crack ids left out of every output (a list, or id: reason)
  C0007: formwork edge, not a crack
accepted: [C0001]         # confirmed by the inspector
unsure: [C0003]           # to be checked on site
notes:                    # printed with the crack's row and detail block
  C0001: confirmed on site with a crack gauge, 0.4 mm
classes:                  # the inspector's width class, used everywhere instead of the measured one
  C0002: {class: 3, reason: gauge reading 0.8 mm on site}
```

Every key is optional. The ids of ``rejected``, ``accepted``, ``unsure``, ``notes`` and ``classes``
are those after the edits (original, merged and split ids). Unknown keys, ids that are not in
the (edited) ``cracks.json``, and an id in two of rejected/accepted/unsure are errors with the
file and line, since a typo would otherwise silently keep a rejected crack. The edits themselves
are measured by projection (``projection.edits``); the report only passes them on.

The review server changes the file through :func:`with_decision` and :func:`with_edit` and writes
:func:`dump_review`'s text (comments in the file are not kept).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from core.errors import UserError
from core.yamlio import load_model, read_yaml

Decision = Literal["accept", "reject", "unsure"]
DECISIONS: tuple[Decision, ...] = get_args(Decision)
"""The inspector's decisions on a crack (besides none)."""
DECISION_SECTIONS: dict[Decision, str] = {"accept": "accepted", "reject": "rejected", "unsure": "unsure"}
"""The section of ``review.yaml`` that holds each decision."""
ID_SECTIONS = ("rejected", "accepted", "unsure", "notes", "classes")
"""The sections keyed by crack id (ids after the edits)."""


def _ids(value: Any) -> Any:
    # Ids may be written as numbers; they are strings everywhere else.
    return [str(item) for item in value] if isinstance(value, list | tuple) else value


def _keyed_by_id(value: Any) -> Any:
    return {str(key): item for key, item in value.items()} if isinstance(value, dict) else value


class ReviewEdit(BaseModel):
    """One edit of ``edits``: ``merge: [id, id]``, or ``split: id`` with ``at_m: [x, y, z]`` (ENU, m)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    merge: tuple[str, str] | None = None
    split: str | None = None
    at_m: tuple[float, float, float] | None = None

    @field_validator("merge", mode="before")
    @classmethod
    def _merge_ids(cls, value: Any) -> Any:
        return _ids(value)

    @field_validator("split", mode="before")
    @classmethod
    def _split_id(cls, value: Any) -> Any:
        return str(value) if isinstance(value, int) else value

    @model_validator(mode="after")
    def _one_kind(self) -> ReviewEdit:
        if (self.merge is None) == (self.split is None):
            raise ValueError("an edit is either 'merge: [id, id]' or 'split: id' with 'at_m: [x, y, z]'")
        if self.merge is not None and (self.at_m is not None or self.merge[0] == self.merge[1]):
            raise ValueError("a merge names two different ids and no at_m")
        if self.split is not None and self.at_m is None:
            raise ValueError("a split needs 'at_m: [x, y, z]' (m, the point to cut at)")
        return self

    @property
    def ids(self) -> tuple[str, ...]:
        """The ids the edit consumes."""
        return self.merge if self.merge is not None else (str(self.split),)

    def describe(self) -> str:
        """The edit in words, for messages and the PDF: ``merge C0004, C0005``, ``split C0006``."""
        return f"merge {', '.join(self.ids)}" if self.merge is not None else f"split {self.split}"


class ReviewedClass(BaseModel):
    """The inspector's width class of one crack, with the reason."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    number: int = Field(alias="class", ge=1)
    reason: str


class ReviewSpec(BaseModel):
    """The keys of ``review.yaml``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    reviewer: str | None = None
    date: dt.date | None = None
    edits: list[ReviewEdit] = []
    rejected: dict[str, str | None] = {}
    accepted: list[str] = []
    unsure: list[str] = []
    notes: dict[str, str] = {}
    classes: dict[str, ReviewedClass] = {}

    @field_validator("rejected", mode="before")
    @classmethod
    def _list_or_mapping(cls, value: Any) -> Any:
        # A plain list of ids is the common case.
        if isinstance(value, list):
            return {str(item): None for item in value}
        return _keyed_by_id(value)

    @field_validator("accepted", "unsure", mode="before")
    @classmethod
    def _string_list(cls, value: Any) -> Any:
        return _ids(value)

    @field_validator("notes", "classes", mode="before")
    @classmethod
    def _string_ids(cls, value: Any) -> Any:
        return _keyed_by_id(value)


@dataclass(frozen=True)
class Review:
    """A loaded review: the spec, the file it came from (None when there is no review) and its key lines."""

    spec: ReviewSpec = field(default_factory=ReviewSpec)
    path: Path | None = None
    lines: Mapping[tuple[Any, ...], int] = field(default_factory=dict, compare=False, repr=False)

    def is_rejected(self, crack_id: str) -> bool:
        """Whether the inspector rejected ``crack_id``."""
        return crack_id in self.spec.rejected

    def decision(self, crack_id: str) -> Decision | None:
        """The inspector's decision on ``crack_id``: accept, reject, unsure, or None (not decided)."""
        for decision, section in DECISION_SECTIONS.items():
            if crack_id in getattr(self.spec, section):
                return decision
        return None

    def note(self, crack_id: str) -> str | None:
        """The inspector's text on ``crack_id``: the rejection's reason (else its note) for a rejected crack,
        the note for any other."""
        if self.is_rejected(crack_id) and self.spec.rejected[crack_id]:
            return self.spec.rejected[crack_id]
        return self.spec.notes.get(crack_id)

    def reviewed_class(self, crack_id: str) -> tuple[int, str] | None:
        """The inspector's width class of ``crack_id`` and the reason, if the review gives one."""
        reviewed = self.spec.classes.get(crack_id)
        return None if reviewed is None else (reviewed.number, reviewed.reason)

    def where(self, *key: Any) -> str:
        """``file:line`` of a key of the file (the nearest enclosing key that has a line), else the file."""
        for length in range(len(key), -1, -1):
            if key[:length] in self.lines:
                return f"{self.path}:{self.lines[key[:length]]}"
        return str(self.path)

    def _id_key(self, section: str, crack_id: str) -> tuple[Any, ...]:
        # Mapping sections have a line per id; list sections (rejected may be either) one per position.
        if (section, crack_id) in self.lines:
            return (section, crack_id)
        return (section, list(getattr(self.spec, section)).index(crack_id))

    def check_ids(self, crack_ids: set[str]) -> None:
        """Raise a :class:`UserError` with file and line for an id that is not one of ``crack_ids`` (the ids
        after the edits) and for an id with two decisions (at the later of the two)."""
        for section in ID_SECTIONS:
            for crack_id in getattr(self.spec, section):
                if crack_id not in crack_ids:
                    raise UserError(f"{self.where(*self._id_key(section, crack_id))}: {section}: no crack "
                                    f"{crack_id!r} in cracks.json" + (" after the edits" if self.spec.edits else ""))
        entries = sorted((self.lines.get(self._id_key(section, crack_id), 0), section, crack_id)
                         for section in DECISION_SECTIONS.values() for crack_id in getattr(self.spec, section))
        decided: dict[str, str] = {}
        for _, section, crack_id in entries:
            if crack_id in decided:
                raise UserError(f"{self.where(*self._id_key(section, crack_id))}: {section}: {crack_id!r} is also "
                                f"in {decided[crack_id]}; a crack has one decision")
            decided[crack_id] = section


def load_review(path: Path, crack_ids: set[str] | None = None) -> Review:
    """Read ``review.yaml``; with ``crack_ids`` (the ids after the edits), check its ids
    (:meth:`Review.check_ids`). Any problem is a one-line :class:`UserError` with file and line."""
    data, index = read_yaml(path)
    if data is None:  # an empty file is an empty review
        return Review(ReviewSpec(), path)
    review = Review(load_model(path, ReviewSpec, data, index), path, index)
    if crack_ids is not None:
        review.check_ids(crack_ids)
    return review


def _without(spec: ReviewSpec, crack_ids: tuple[str, ...] | set[str]) -> dict[str, Any]:
    """The id-keyed sections of ``spec`` (new containers) with nothing on ``crack_ids``."""
    return {"rejected": {k: v for k, v in spec.rejected.items() if k not in crack_ids},
            "accepted": [k for k in spec.accepted if k not in crack_ids],
            "unsure": [k for k in spec.unsure if k not in crack_ids],
            "notes": {k: v for k, v in spec.notes.items() if k not in crack_ids},
            "classes": {k: v for k, v in spec.classes.items() if k not in crack_ids}}


def with_decision(spec: ReviewSpec, crack_id: str, decision: Decision | None, note: str | None = None,
                  class_number: int | None = None, class_reason: str | None = None) -> ReviewSpec:
    """A new spec whose entries on ``crack_id`` are exactly these: the decision (None: none), the note (for a
    rejection its reason; None: none) and the inspector's class with its reason (None: the measured class)."""
    sections = _without(spec, {crack_id})
    if decision == "reject":
        sections["rejected"][crack_id] = note
    elif decision is not None:
        sections[DECISION_SECTIONS[decision]].append(crack_id)
    if note is not None and decision != "reject":
        sections["notes"][crack_id] = note
    if class_number is not None:
        sections["classes"][crack_id] = ReviewedClass(number=class_number, reason=class_reason or "")
    return spec.model_copy(update=sections)


def with_edit(spec: ReviewSpec, edit: ReviewEdit | Mapping[str, Any]) -> ReviewSpec:
    """A new spec with ``edit`` (a :class:`ReviewEdit` or its mapping, e.g. ``{"merge": [a, b]}``) appended.

    Decisions, notes and classes on an id the edit consumes go (a merge keeps the first id's, the merged
    crack's id), since that id no longer names a crack and would be an error on loading.
    """
    edit = edit if isinstance(edit, ReviewEdit) else ReviewEdit.model_validate(dict(edit))
    gone = edit.ids[1:] if edit.merge is not None else edit.ids
    return spec.model_copy(update={"edits": [*spec.edits, edit], **_without(spec, gone)})


class _FlowList(list):
    """A list dumped in flow style (``[a, b]``): ids and coordinates read best on one line."""


class _ReviewDumper(yaml.SafeDumper):
    """The YAML dumper of :func:`dump_review`."""


_ReviewDumper.add_representer(
    _FlowList, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))


def dump_review(spec: ReviewSpec) -> str:
    """``review.yaml``'s text for ``spec``, keys in the documented order, empty sections left out;
    :func:`load_review` reads it back as an equal spec."""
    document: dict[str, Any] = {}
    if spec.reviewer is not None:
        document["reviewer"] = spec.reviewer
    if spec.date is not None:
        document["date"] = spec.date
    if spec.edits:
        document["edits"] = [{"merge": _FlowList(e.merge)} if e.merge is not None
                             else {"split": e.split, "at_m": _FlowList(e.at_m or ())} for e in spec.edits]
    if spec.rejected:
        document["rejected"] = dict(spec.rejected)
    for section in ("accepted", "unsure"):
        if getattr(spec, section):
            document[section] = _FlowList(getattr(spec, section))
    if spec.notes:
        document["notes"] = dict(spec.notes)
    if spec.classes:
        document["classes"] = {k: {"class": v.number, "reason": v.reason} for k, v in spec.classes.items()}
    return yaml.dump(document, Dumper=_ReviewDumper, sort_keys=False, allow_unicode=True, width=1000) \
        if document else ""
