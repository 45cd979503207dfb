"""The documents stages exchange: one place for the checks every JSON reader makes, and the flight log's columns."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from core.errors import UserError

FLIGHT_LOG_COLUMNS = ("image", "time_utc", "lat", "lon", "alt_m", "yaw_deg", "gimbal_pitch_deg")
"""The flight log CSV's header (CONTRACTS.md, "Flight log CSV"): what the simulator writes and the frames read."""


def read_document(path: Path, schema: str | None = None, what: str = "JSON") -> dict[str, Any]:
    """The JSON object in ``path``, checked to carry ``schema`` when given.

    ``what`` names the document in messages ("plan", "cracks"); every problem (unreadable
    file, invalid JSON, not an object, another schema) is a one-line :class:`UserError`.
    """
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise UserError(f"{path}: cannot read {what}: {err}") from err
    if not isinstance(document, dict):
        raise UserError(f"{path}: expected a JSON object ({what})")
    if schema is not None and document.get("schema") != schema:
        raise UserError(f"{path}: not a {what} file (schema must be {schema!r}, got {document.get('schema')!r})")
    return document
