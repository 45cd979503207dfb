"""Test-wide rules and fixtures: in CI (``CI=true``) a test may skip only for a GPU; the tiny job.

A skip hides a missing install step as well as a green run does (the glTF validator and
``pdftoppm`` were skipped on every fresh machine): where CI should have everything, a skip
whose reason is not about a GPU (the words "GPU" or "CUDA") is turned into a failure that
says what was missing.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from pipeline.commands import report_workspace
from simulator.simulate import simulate
from tests.fixtures import STRUCTURE, TOWER
from tests.test_report_workspace import make_workspace
from webreview.server import ReviewServer, review_server

GPU_REASON = re.compile(r"\b(GPU|CUDA)\b", re.IGNORECASE)


def in_ci() -> bool:
    """True where CI runs the suite (``CI`` set to a true value, as CI services and ``.ci/run`` do)."""
    return os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}


def skip_allowed(reason: str) -> bool:
    """Whether a skip with this reason may stand in CI: only a GPU (or CUDA) the machine lacks."""
    return bool(GPU_REASON.search(reason))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()
    if not (report.skipped and in_ci()) or hasattr(report, "wasxfail"):
        return
    reason = (report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)).removeprefix(
        "Skipped: ")
    if not skip_allowed(reason):
        report.outcome = "failed"
        report.longrepr = f"skipped in CI, where only a missing GPU may skip a test: {reason}"


@pytest.fixture(scope="session")
def tiny_job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A job over 12 simulated images at scale 0.2, one shot per stop: the Otsu segmentation, no depth maps
    and single-threaded COLMAP, so every stage runs in seconds and repeatably."""
    root = tmp_path_factory.mktemp("tiny")
    plan = make_plan(load_inspection_spec(TOWER))
    plan = replace(plan, waypoints=[replace(wp, shots=min(wp.shots, 1)) for wp in plan.waypoints])
    flight = simulate(write_plan(plan, root / "plan.json"), TOWER, root / "data", scale=0.2, max_images=12)
    job = root / "job.yaml"
    job.write_text(f"{STRUCTURE}\ninputs:\n  images: {flight / 'images'}\n  flight_log: {flight / 'flight_log.csv'}\n"
                   "stages:\n  segmentation: {mode: otsu}\n  dense: {enabled: false}\n  sfm: {num_threads: 1}\n")
    return job


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[Path, ReviewServer]]:
    """A small reported workspace (five cracks, two images) served by the review server on a free port."""
    work = make_workspace(tmp_path, images=2)
    report_workspace(work)
    server = review_server(work, port=0)
    server.serve_in_thread()
    yield work, server
    server.shutdown()
    server.server_close()
