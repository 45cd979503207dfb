"""Per-item resume inside a stage: the finished items of a run that did not finish, kept for the next run.

A stage whose work is many independent items (images, views) saves each finished item's files in its
partial area (:meth:`core.workspace.Workspace.partial_dir`), a batch of items at a time, under a key
that hashes what determines the item (its input files' content, the stage's options, the software
version). A rerun after a kill or a crash copies a saved item's files instead of computing it again, so
its output is the same, byte for byte. The area lies beside the stage's folder, outside the temporary
folder the runner replaces that folder with, and is removed once the stage has finished.

Layout: ``AREA/<options hash>/<batch>/<item key>/<files>``. Each batch folder is written whole by
:func:`core.atomic.atomic_dir`, so a kill leaves complete batches and at most one temporary folder,
which the next :meth:`PartialStore.open` removes with what other options left.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core import __version__
from core.atomic import atomic_dir, remove_stale_temps

ItemFiles = Mapping[str, Path | bytes]
"""An item's files: name in the item's folder -> the file to copy there, or its content."""


def digest(*parts: Any) -> str:
    """SHA-256 (hex) of ``parts`` as JSON (keys sorted; paths and other objects by ``str``)."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of a file's content."""
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


@dataclass(frozen=True)
class PartialStore:
    """The saved items of one stage's options (module docstring); picklable, for Ray tasks."""

    root: Path

    @classmethod
    def open(cls, area: Path, *options: Any) -> PartialStore:
        """The store of ``options`` (the stage's options and whatever else decides every item) in ``area``.

        Removes what runs with other options or another software version left there (they can never be
        reused), and the temporary folder of a batch a kill interrupted. Call it where no writer is active
        (before the stage fans its items out; the runner holds the workspace lock).
        """
        area = Path(area)
        root = area / digest(__version__, *options)[:16]
        root.mkdir(parents=True, exist_ok=True)
        for other in area.iterdir():
            if other.is_dir() and other != root:
                shutil.rmtree(other)
            elif other != root:
                other.unlink()
        remove_stale_temps(root)
        return cls(root)

    def index(self) -> dict[str, Path]:
        """``{item key: its folder}`` of every saved item."""
        return {item.name: item for batch in sorted(self.root.iterdir()) if not batch.name.startswith(".")
                for item in batch.iterdir()}

    def save(self, items: Mapping[str, ItemFiles]) -> None:
        """Save a batch of finished items, ``{item key: its files}``, atomically (all of them or none)."""
        if not items:
            return
        with atomic_dir(self.root / digest(*sorted(items))[:16]) as batch:
            for key, files in items.items():
                folder = batch / key
                folder.mkdir()
                for name, source in files.items():
                    if isinstance(source, bytes):
                        (folder / name).write_bytes(source)
                    else:
                        shutil.copyfile(source, folder / name)


def restore(item: Path, targets: Mapping[str, Path]) -> None:
    """Copy a saved item's files (``{name in the item: where it goes}``) to where the stage writes them."""
    for name, target in targets.items():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(item / name, target)
