"""Inspection specs from command-line flags (alone or over a YAML spec): ``towerscan plan --radius 1.75 ...``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from core.errors import UserError
from core.yamlio import format_validation_error, read_yaml
from flightplan.spec import InspectionSpec

# flag -> (path in the spec, type, nargs, help); a bool flag takes no value and sets True
FLAGS: dict[str, tuple[tuple[str, ...], type, int | str | None, str]] = {
    "type": (("structure", "type"), str, None, "cylinder | frustum | box"),
    "height": (("structure", "height_m"), float, None, "structure height, m"),
    "radius": (("structure", "base_radius_m"), float, None, "base radius (cylinder, frustum), m"),
    "top_radius": (("structure", "top_radius_m"), float, None, "top radius (frustum), m"),
    "width": (("structure", "width_m"), float, None, "box width along x (east), m"),
    "depth": (("structure", "depth_m"), float, None, "box depth along y (north), m"),
    "rotation": (("structure", "rotation_deg"), float, None, "box rotation, deg clockwise from above"),
    "lat": (("structure", "reference", "lat"), float, None, "latitude of the base centre, deg"),
    "lon": (("structure", "reference", "lon"), float, None, "longitude of the base centre, deg"),
    "alt": (("structure", "reference", "alt_m"), float, None, "ellipsoidal height of the base centre, m"),
    "camera": (("camera",), str, None, "camera preset name"),
    "standoff": (("mission", "standoff_m"), float, None, "distance from the surface, m"),
    "min_crack_width": (("mission", "min_crack_width_mm"), float, None, "thinnest crack to resolve, mm"),
    "pixels_across": (("mission", "pixels_across_crack"), float, None, "pixels across that crack"),
    "overlap": (("mission", "overlap"), float, None, "horizontal overlap, 0-1"),
    "vertical_overlap": (("mission", "vertical_overlap"), float, None, "vertical overlap, 0-1"),
    "scheme": (("mission", "scheme"), str, None, "vertical | circumferential"),
    "burst": (("mission", "burst"), int, None, "shots per stop"),
    "speed": (("mission", "speed_m_s"), float, None, "cruise speed, m/s"),
    "battery_min": (("mission", "battery_min"), float, None, "battery endurance, min"),
    "allow_above_ceiling": (("mission", "allow_above_ceiling"), bool, 0, "fly above max_alt_agl_m (with permission)"),
    "azimuth": (("region", "azimuth_deg"), float, 2, "azimuth range A0 A1, deg"),
    "heights": (("region", "height_m"), float, 2, "height range H0 H1, m"),
    "faces": (("region", "faces"), str, "+", "box faces to cover"),
}


def add_spec_flags(parser: argparse.ArgumentParser) -> None:
    """Add every spec flag (``--radius``, ``--standoff`` ...) to ``parser``."""
    group = parser.add_argument_group("spec flags (override the YAML, or replace it)")
    for name, (_, kind, nargs, help_text) in FLAGS.items():
        flag = f"--{name.replace('_', '-')}"
        if kind is bool:
            group.add_argument(flag, dest=f"spec_{name}", action="store_const", const=True, help=help_text)
        else:
            group.add_argument(flag, dest=f"spec_{name}", type=kind, nargs=nargs, help=help_text)


def _flag_for(loc: tuple[Any, ...]) -> str | None:
    if loc[:1] == ("structure",) and len(loc) > 2:  # drop the discriminated union's tag
        loc = (loc[0], *loc[2:])
    for name, (path, _, _, _) in FLAGS.items():
        if tuple(loc[:len(path)]) == path:
            return f"--{name.replace('_', '-')}"
    return None


def spec_from_flags(spec_path: Path | None, args: argparse.Namespace) -> InspectionSpec:
    """The spec of ``spec_path`` (if any) with the flags set in ``args`` written over it."""
    data: dict[str, Any] = {}
    index: dict[tuple[Any, ...], int] = {}
    if spec_path is not None:
        loaded, index = read_yaml(spec_path)
        if not isinstance(loaded, dict):
            raise UserError(f"{spec_path}: expected a mapping of sections at the top")
        data = loaded
    given = set()
    for name, (path, _, _, _) in FLAGS.items():
        value = getattr(args, f"spec_{name}", None)
        if value is None:
            continue
        given.add(name)
        node = data
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = value
    if spec_path is None and not given:
        raise UserError("plan: give a spec YAML or spec flags (--type, --height, --radius, ...)")
    if "standoff" in given and not {"min_crack_width", "pixels_across"} & given:
        data.get("mission", {}).pop("min_crack_width_mm", None)
        data.get("mission", {}).pop("pixels_across_crack", None)
    try:
        return InspectionSpec.model_validate(data, context={"base_dir": spec_path.parent if spec_path else Path.cwd()})
    except ValidationError as err:
        first = err.errors()[0]
        flag = _flag_for(tuple(first["loc"]))
        if flag and (spec_path is None or getattr(args, f"spec_{flag[2:].replace('-', '_')}", None) is not None):
            raise UserError(f"{flag}: {first['msg']}") from err
        raise UserError(format_validation_error(spec_path or Path("flags"), err, index)) from err
