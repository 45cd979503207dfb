"""The inspector's review, ``review.yaml`` in the workspace: corrects a report without rerunning anything.

```yaml
reviewer: A. Inspector
date: 2024-06-03
rejected:                 # crack ids left out of every output (a list, or id: reason)
  C0007: formwork edge, not a crack
notes:                    # printed with the crack's row and detail block
  C0001: confirmed on site with a crack gauge, 0.4 mm
```

Every key is optional; unknown keys, and ids that are not in ``cracks.json``, are errors
with the file and line, since a typo would otherwise silently keep a rejected crack.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, field_validator

from core.errors import UserError
from core.yamlio import load_model, read_yaml


class ReviewSpec(BaseModel):
    """The keys of ``review.yaml``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    reviewer: str | None = None
    date: dt.date | None = None
    rejected: dict[str, str | None] = {}
    notes: dict[str, str] = {}

    @field_validator("rejected", mode="before")
    @classmethod
    def _list_or_mapping(cls, value: Any) -> Any:
        # A plain list of ids is the common case; ids may be written as numbers.
        if isinstance(value, list):
            return {str(item): None for item in value}
        if isinstance(value, dict):
            return {str(key): reason for key, reason in value.items()}
        return value

    @field_validator("notes", mode="before")
    @classmethod
    def _string_ids(cls, value: Any) -> Any:
        return {str(key): note for key, note in value.items()} if isinstance(value, dict) else value


@dataclass(frozen=True)
class Review:
    """A loaded review: the spec and the file it came from (None when there is no review)."""

    spec: ReviewSpec = field(default_factory=ReviewSpec)
    path: Path | None = None

    def is_rejected(self, crack_id: str) -> bool:
        """Whether the inspector rejected ``crack_id``."""
        return crack_id in self.spec.rejected

    def note(self, crack_id: str) -> str | None:
        """The inspector's note on ``crack_id``, if any."""
        return self.spec.notes.get(crack_id)


def load_review(path: Path, crack_ids: set[str]) -> Review:
    """Read ``review.yaml``; an id that is not one of ``crack_ids`` is a :class:`UserError`."""
    data, index = read_yaml(path)
    if data is None:  # an empty file is an empty review
        return Review(ReviewSpec(), path)
    spec = load_model(path, ReviewSpec, data, index)
    for section in ("rejected", "notes"):
        for crack_id in getattr(spec, section):
            if crack_id not in crack_ids:
                line = index.get((section, crack_id)) or index.get((section,))
                where = f"{path}:{line}" if line else str(path)
                raise UserError(f"{where}: {section}: no crack {crack_id!r} in cracks.json")
    return Review(spec, path)
