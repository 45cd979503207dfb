"""Comparing two workspaces of the same job: "identical results" as issue 9 defines them.

Two runs of a job (on two executors, or one killed and resumed) must give the same
``cracks.json`` numbers to 1e-6 and the same report files, PDF timestamps aside. With
``sfm: {num_threads: 1}`` every stage of the chain is repeatable, so the comparison is
strict everywhere: every file of every stage folder is compared, JSON as numbers (timings,
``reused_items``, and the workspace's own path left out), the PDF as its text (its creation time and ID
differ, and the processing time it states), the CNN's 16-bit confidence grids to one step
of 1/65535 (torch's sums depend on its thread count, and Ray gives a 1-CPU task one
thread: a cell on a rounding boundary moves by a step), everything else byte for byte.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np

TIMING_KEYS = frozenset({"timings_s", "seconds", "depth_timings_s", "depth_s_per_megapixel", "duration_s"})
RUN_KEYS = TIMING_KEYS | {"reused_items"}
"""What differs between runs of one job: the timings, and how many items a resumed run took from its partial area."""


def files(folder: Path) -> list[str]:
    """The files of a stage folder. Hidden files are left out: the dense stage leaves a pycolmap side file
    with a random name (``.fused.ply.XXXX.ply.vis``) that differs from run to run."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.is_file() and not any(part.startswith(".") for part in p.relative_to(folder).parts))


def without_workspace(text: str, workspace: Path) -> str:
    """``text`` with the workspace's path (as given, and resolved) replaced by a placeholder."""
    return text.replace(str(workspace.resolve()), "WORKSPACE").replace(str(workspace), "WORKSPACE")


def comparable(document: Any, workspace: Path) -> Any:
    """A JSON document less what differs between runs (``RUN_KEYS``), with the workspace's path replaced by a
    placeholder."""
    if isinstance(document, dict):
        return {key: comparable(value, workspace) for key, value in document.items() if key not in RUN_KEYS}
    if isinstance(document, list):
        return [comparable(value, workspace) for value in document]
    if isinstance(document, str):
        return without_workspace(document, workspace)
    return document


def assert_close(mine: Any, theirs: Any, where: str, tolerance: float = 1e-6) -> None:
    """Equal JSON values, floats to ``tolerance`` (relative to their size, and absolute below 1)."""
    if isinstance(mine, dict) and isinstance(theirs, dict):
        assert list(mine) == list(theirs), f"{where}: keys {list(mine)} != {list(theirs)}"
        for key in mine:
            assert_close(mine[key], theirs[key], f"{where}.{key}", tolerance)
    elif isinstance(mine, list) and isinstance(theirs, list):
        assert len(mine) == len(theirs), f"{where}: {len(mine)} items != {len(theirs)}"
        for index, (a, b) in enumerate(zip(mine, theirs, strict=True)):
            assert_close(a, b, f"{where}[{index}]", tolerance)
    elif isinstance(mine, float) or isinstance(theirs, float):
        assert math.isclose(mine, theirs, rel_tol=tolerance, abs_tol=tolerance), f"{where}: {mine} != {theirs}"
    else:
        assert mine == theirs, f"{where}: {mine!r} != {theirs!r}"


def pdf_text(path: Path, workspace: Path) -> str:
    """The text of a PDF (poppler's pdftotext: no creation time, no document ID), less the workspace path
    and the line that gives the stages' processing time.

    Compare workspaces whose paths have the same length: the report prints the path, and a longer
    one may wrap differently."""
    text = subprocess.run(["pdftotext", str(path), "-"], capture_output=True, text=True, check=True).stdout
    lines = [line for line in text.splitlines() if "min of processing" not in line]
    return without_workspace("\n".join(lines), workspace)


def assert_same_results(mine: Path, theirs: Path, stages: list[str]) -> None:
    """Every file of every stage of two workspaces of one job is the same result (module docstring)."""
    for stage in stages:
        assert files(mine / stage) == files(theirs / stage), stage
        for rel in files(theirs / stage):
            a, b = mine / stage / rel, theirs / stage / rel
            where = f"{stage}/{rel}"
            if a.suffix == ".json":
                assert_close(comparable(json.loads(a.read_text()), mine),
                             comparable(json.loads(b.read_text()), theirs), where)
            elif a.suffix == ".pdf":
                assert pdf_text(a, mine) == pdf_text(b, theirs), where
            elif rel.endswith(".grid.png"):
                grid_a, grid_b = (cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.int64) for path in (a, b))
                assert grid_a.shape == grid_b.shape and np.abs(grid_a - grid_b).max() <= 1, where
            else:
                assert a.read_bytes() == b.read_bytes(), where
