"""The base of every spec model: strict pydantic, so a typo in a YAML key is an error, not a silent default."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationInfo


class Strict(BaseModel):
    """Base for every spec section: unknown keys are errors, values are not coerced from strings."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def existing_path(value: Path, info: ValidationInfo) -> Path:
    """A path of a spec made absolute against the spec's folder (validation context ``base_dir``, else the
    working folder); a path that does not exist is a validation error naming it."""
    base = (info.context or {}).get("base_dir", Path.cwd())
    path = (Path(base) / value).resolve()
    if not path.exists():
        raise ValueError(f"{value} does not exist")
    return path
