"""A stage's output files as written, recorded in the manifest and verified on every resume.

Per stage the manifest's ``output_files`` holds, for each file the stage wrote (by its path in the
workspace, as ``outputs`` lists it), ``{sha256, size, mtime_ns}``; a symbolic link (``frames/images/``
links the selected images of the job) is recorded by its target, ``{link}``, since what it points to
is one of the job's input files, which the runner fingerprints itself.

A resume compares each file's size and ``mtime_ns`` with the record first and hashes only a file
whose stat differs: on the demo workspace (176 MB, most of it dense/) hashing every output takes
0.16 s with a warm page cache and 0.35 s cold, the stat check 1 ms, and a full job's depth maps are
tens of GB. Truncation, deletion and any rewrite (which sets the mtime) are caught by the stat; only
an edit that keeps the size and restores the mtime to the nanosecond would pass it. A file whose
stat differs but whose content matches (a copy that kept no times, ``cp -r``) is as written: its
record takes the new stat, so that the next resume does not hash it again.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
from pathlib import Path
from typing import Any


def sha256_file(path: Path) -> str:
    """The SHA-256 of a file's content, read in chunks (outputs reach gigabytes)."""
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def file_record(path: Path) -> dict[str, Any]:
    """What the manifest records of one output file: its link target, or its content hash, size and mtime."""
    if path.is_symlink():
        return {"link": os.readlink(path)}
    status = path.stat()
    return {"sha256": sha256_file(path), "size": status.st_size, "mtime_ns": status.st_mtime_ns}


def record_outputs(root: Path, outputs: list[str]) -> dict[str, dict[str, Any]]:
    """The records of ``outputs`` (paths relative to the workspace ``root``), by path."""
    return {rel: file_record(root / rel) for rel in outputs}


def outputs_digest(files: dict[str, dict[str, Any]]) -> str:
    """One hash of what a stage wrote: its files' names and contents (or link targets), not their times."""
    identities = {rel: record.get("sha256") or f"link:{record['link']}" for rel, record in files.items()}
    return hashlib.sha256(json.dumps(identities, sort_keys=True).encode()).hexdigest()


def files_read_hashes(paths: list[Path]) -> dict[str, str | None]:
    """The content hash of each file a stage reads besides the stage folders (None: it does not exist)."""
    return {str(path): sha256_file(path) if path.is_file() else None for path in paths}


def _in_stage(rel: str) -> str:
    """``mesh/mesh.ply`` as the mesh stage's own file, ``mesh.ply``."""
    return str(Path(*Path(rel).parts[1:]))


def output_change(root: Path, files: dict[str, dict[str, Any]]) -> tuple[str | None, bool]:
    """Whether the recorded outputs under the workspace ``root`` are still what was written.

    Returns (why not, one line naming the first file that differs, or None; whether a record took a
    new stat after its content was found unchanged, so that the manifest is worth saving).
    """
    refreshed = False
    for rel, record in files.items():
        path = root / rel
        try:
            status = path.lstat()
        except FileNotFoundError:
            return f"output {_in_stage(rel)} is missing", refreshed
        if "link" in record:
            if not stat.S_ISLNK(status.st_mode) or os.readlink(path) != record["link"]:
                return f"output {_in_stage(rel)} changed since it was written", refreshed
            continue
        if not stat.S_ISREG(status.st_mode) or status.st_size != record["size"]:
            return f"output {_in_stage(rel)} changed since it was written", refreshed
        if status.st_mtime_ns == record["mtime_ns"]:
            continue
        if sha256_file(path) != record["sha256"]:
            return f"output {_in_stage(rel)} changed since it was written", refreshed
        record["mtime_ns"] = status.st_mtime_ns
        refreshed = True
    return None, refreshed
