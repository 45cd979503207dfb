"""review.yaml: rejected cracks left out everywhere and listed, notes printed, strict keys and ids."""

from __future__ import annotations

import csv
import json

import pytest
import trimesh

from core.errors import UserError
from pipeline.commands import report_workspace
from tests.test_report_pdf import pdf_text
from tests.test_report_workspace import make_workspace

REVIEW = """\
reviewer: B. Reviewer
date: 2024-06-03
rejected:
  C002: formwork edge, not a crack
notes:
  C001: confirmed on site with a crack gauge
"""


def test_review_is_honoured(tmp_path):
    work = make_workspace(tmp_path, images=1, plan=False, stats=False)
    (work / "review.yaml").write_text(REVIEW)
    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "Rejected on review" in text and "formwork edge, not a crack" in text
    assert "confirmed on site with a crack gauge" in text and "B. Reviewer" in text and "2024-06-03" in text
    assert "4 (1 rejected on review)" in text
    rows = list(csv.DictReader((work / "report" / "cracks.csv").read_text().splitlines()))
    assert "C002" not in {r["id"] for r in rows}
    assert next(r for r in rows if r["id"] == "C001")["note"] == "confirmed on site with a crack gauge"
    geo = json.loads((work / "report" / "cracks.geojson").read_text())
    assert "C002" not in {f["properties"]["id"] for f in geo["features"]}
    assert "C002" not in trimesh.load(work / "report" / "model.glb").graph.nodes_geometry


def test_review_as_a_list_of_ids(tmp_path):
    work = make_workspace(tmp_path, images=0, mesh=False, plan=False, stats=False)
    (work / "review.yaml").write_text("rejected: [C004, C005]\n")
    report_workspace(work)
    rows = list(csv.DictReader((work / "report" / "cracks.csv").read_text().splitlines()))
    assert {r["id"] for r in rows} == {"C001", "C002", "C003"}


@pytest.mark.parametrize(("text", "message"), [
    ("reviewer: X\nrejectd: [C001]\n", r"review.yaml:2: rejectd: unknown key"),
    ("notes:\n  C999: typo\n", r"review.yaml:2: notes: no crack 'C999' in cracks.json"),
    ("date: yesterday\n", r"review.yaml:1: date:"),
])
def test_review_mistakes_are_one_line_errors(tmp_path, text, message):
    work = make_workspace(tmp_path, images=0, mesh=False, plan=False, stats=False)
    (work / "review.yaml").write_text(text)
    with pytest.raises(UserError, match=message):
        report_workspace(work)
