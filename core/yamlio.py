"""Strict YAML loading: safe loader, line numbers for every key, pydantic errors as one line.

Specs are validated with pydantic models that forbid unknown keys; a validation
error is reported as ``file:line: field.path: message`` so that an engineer sees
at once which key of which file is wrong.

Every YAML document towerscan reads goes through :func:`read_yaml`, which bounds what a
file can cost before anything is built from it: its size (:data:`MAX_YAML_BYTES`) and the
nodes its aliases repeat (:data:`MAX_ALIAS_NODES`; a "billion laughs" file of nested aliases
is a few hundred bytes that expand to billions of nodes).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from core.errors import UserError

ModelT = TypeVar("ModelT", bound=BaseModel)

MAX_YAML_BYTES = 4 * 1024 * 1024
"""Largest YAML file read. Specs, jobs and scenes are a few kB and a review.yaml of thousands of cracks under
1 MiB; 4 MiB bounds the pure-Python parse of a mistaken file (a log, a point cloud) to seconds."""
MAX_ALIAS_NODES = 10_000
"""Most nodes that aliases may repeat in one document, counted as expanded. Reusing an anchored camera or
surface block a few dozen times stays far below; nested aliases (each level repeating the one below) exceed it
after a few levels, before the repetition is expanded by the line index or by validation."""


class _LineLoader(yaml.SafeLoader):
    """A SafeLoader that remembers the source line of every mapping key and sequence item."""


def _construct_mapping(loader: _LineLoader, node: yaml.MappingNode) -> dict[str, Any]:
    mapping: dict[str, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in mapping:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        mapping[key] = loader.construct_object(value_node, deep=True)
    return mapping


_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _line_index(node: yaml.Node, path: tuple[Any, ...], index: dict[tuple[Any, ...], int]) -> None:
    """Record the 1-based line of each path (tuple of keys / list indices) below ``node``."""
    index.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            child = (*path, key_node.value)
            index[child] = key_node.start_mark.line + 1
            _line_index(value_node, child, index)
    elif isinstance(node, yaml.SequenceNode):
        for position, item in enumerate(node.value):
            _line_index(item, (*path, position), index)


def _check_aliases(path: Path, root: yaml.Node) -> None:
    """Refuse a document whose aliases repeat more than :data:`MAX_ALIAS_NODES` nodes, or refer to themselves.

    A composed document shares one node object between its anchor and every alias of it, so the first visit
    of a node (in document order) is its anchor and every later one an alias; each node's expanded size is
    computed once, which keeps this linear in the file even when the expansion is not.
    """
    sizes: dict[int, int] = {}
    repeated = 0

    def expanded_size(node: yaml.Node) -> int:
        nonlocal repeated
        known = sizes.get(id(node))
        if known == 0:  # reached again while its own children are being counted
            raise UserError(f"{path}:{node.start_mark.line + 1}: invalid YAML: an alias refers to a node "
                            "that contains it (a recursive document)")
        if known is not None:
            repeated += known
            if repeated > MAX_ALIAS_NODES:
                raise UserError(f"{path}:{node.start_mark.line + 1}: invalid YAML: aliases repeat more than "
                                f"{MAX_ALIAS_NODES:,} nodes (nested aliases, a 'billion laughs' document?)")
            return known
        sizes[id(node)] = 0
        children: list[yaml.Node] = []
        if isinstance(node, yaml.MappingNode):
            children = [child for pair in node.value for child in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = node.value
        size = 1 + sum(expanded_size(child) for child in children)
        sizes[id(node)] = size
        return size

    expanded_size(root)


def read_yaml(path: Path) -> tuple[Any, dict[tuple[Any, ...], int]]:
    """Load a YAML file safely; return the data and a map from key path to line number.

    A file over :data:`MAX_YAML_BYTES`, or whose aliases repeat over :data:`MAX_ALIAS_NODES` nodes, is a
    :class:`UserError` raised before anything is built from it.
    """
    try:
        with path.open("rb") as stream:
            raw = stream.read(MAX_YAML_BYTES + 1)
    except OSError as err:
        raise UserError(f"{path}: cannot read: {err.strerror or err}") from err
    if len(raw) > MAX_YAML_BYTES:
        raise UserError(f"{path}: too large for a YAML document (over {MAX_YAML_BYTES // (1024 * 1024)} MiB)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise UserError(f"{path}: not UTF-8 text (byte {err.start}): not a YAML document?") from err
    loader = _LineLoader(text)
    try:
        node = loader.get_single_node()
        if node is not None:
            _check_aliases(path, node)
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise UserError(f"{path}{where}: invalid YAML: {problem}") from err
    except RecursionError as err:
        raise UserError(f"{path}: invalid YAML: nested too deeply") from err
    finally:
        loader.dispose()
    index: dict[tuple[Any, ...], int] = {}
    if node is not None:
        _line_index(node, (), index)
    return data, index


def _nearest_line(index: dict[tuple[Any, ...], int], loc: tuple[Any, ...]) -> int | None:
    """The line of the longest prefix of ``loc`` that the file has (pydantic adds union tags)."""
    for length in range(len(loc), -1, -1):
        if loc[:length] in index:
            return index[loc[:length]]
    return None


def format_validation_error(path: Path, err: ValidationError, index: dict[tuple[Any, ...], int]) -> str:
    """Turn the first pydantic error into ``file:line: field: message``."""
    first = err.errors()[0]
    loc = tuple(first["loc"])
    if first["type"] in ("union_tag_invalid", "union_tag_not_found"):
        # Point at the tag key itself ('type'), not at the section holding it.
        loc = (*loc, str(first.get("ctx", {}).get("discriminator", "type")).strip("'"))
    clean = _file_location(loc, index)
    line = _nearest_line(index, clean)
    field = ".".join(str(p) for p in clean) or "(top)"
    message = first["msg"]
    if first["type"] == "extra_forbidden":
        message = "unknown key"
    elif first["type"] == "missing":
        message = "missing field"
    where = f"{path}:{line}" if line else f"{path}"
    extra = len(err.errors()) - 1
    tail = f" (and {extra} more problem{'s' if extra > 1 else ''})" if extra else ""
    return f"{where}: {field}: {message}{tail}"


def _file_location(loc: tuple[Any, ...], index: dict[tuple[Any, ...], int]) -> tuple[Any, ...]:
    """Drop the parts pydantic inserts that are not keys of the file (discriminated-union tags).

    ``('structure', 'cylinder', 'base_radius_m')`` becomes ``('structure', 'base_radius_m')``;
    the last part is always kept, since a missing field is by nature not in the file.
    """
    kept: list[Any] = []
    for position, part in enumerate(loc):
        if position == len(loc) - 1 or (*kept, part) in index:
            kept.append(part)
    return tuple(kept)


def load_model(path: Path, model: type[ModelT], data: Any | None = None,
               index: dict[tuple[Any, ...], int] | None = None) -> ModelT:
    """Read ``path`` and validate it as ``model``; any problem is a one-line :class:`UserError`."""
    if data is None or index is None:
        data, index = read_yaml(path)
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a mapping of sections at the top, got {type(data).__name__}")
    try:
        return model.model_validate(data, context={"base_dir": path.parent})
    except ValidationError as err:
        raise UserError(format_validation_error(path, err, index)) from err
