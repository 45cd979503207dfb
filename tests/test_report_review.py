"""review.yaml: rejected cracks left out everywhere and listed, notes printed, strict keys and ids; the inspector's
merges and splits measured anew, decisions and classes honoured; the server's changes written back."""

from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest
import trimesh

from core.errors import UserError
from pipeline.commands import report_workspace
from projection.edits import apply_review_edits
from projection.ids import RERUN, EarlierCracks, assign_ids
from reports.inputs import load_inputs
from reports.review import ReviewSpec, dump_review, load_review, with_decision, with_edit
from tests.contracts import assert_conforms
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


FULL = """\
reviewer: A. Inspector
date: 2024-06-03
edits:
  - merge: [C0004, C0005]
  - split: C0006
    at_m: [1.20, -3.40, 25.10]
rejected: {C0007: formwork edge}
accepted: [C0001]
unsure: [C0003, 12]
notes: {C0001: confirmed with a crack gauge}
classes:
  C0002: {class: 3, reason: gauge reading 0.8 mm on site}
"""


def test_dump_review_reads_back_identically(tmp_path):
    path = tmp_path / "review.yaml"
    path.write_text(FULL)
    review = load_review(path)
    assert (review.decision("C0001"), review.decision("C0003"), review.decision("12")) == ("accept", "unsure",
                                                                                             "unsure")
    assert (review.decision("C0007"), review.decision("C0002")) == ("reject", None)
    assert (review.note("C0007"), review.note("C0001")) == ("formwork edge", "confirmed with a crack gauge")
    assert review.reviewed_class("C0002") == (3, "gauge reading 0.8 mm on site")
    assert review.reviewed_class("C0001") is None
    changed = with_edit(with_decision(review.spec, "C0002", "reject", "shadow", None, None), {"split": "C0004",
                                                                                              "at_m": [1, 2, 3]})
    changed = with_decision(changed, "C0001", None, None, 2, "second opinion")
    for spec in (review.spec, changed, ReviewSpec()):
        path.write_text(dump_review(spec))
        assert load_review(path).spec == spec
    assert (changed.rejected["C0002"], changed.classes.get("C0002")) == ("shadow", None)
    assert "C0001" not in changed.accepted and "C0001" not in changed.notes
    assert changed.classes["C0001"].number == 2 and changed.edits[-1].split == "C0004"
    # The split consumed C0004's id: nothing may be left on it.
    split = with_edit(with_decision(ReviewSpec(), "C0004", "accept"), {"split": "C0004", "at_m": [0, 0, 0]})
    assert split.accepted == []


def _point_between(crack: dict, first: int) -> list[float]:
    """The middle of the chord between two vertices of a crack's polyline."""
    points = np.asarray(crack["polyline_m"])
    return ((points[first] + points[first + 1]) / 2.0).round(6).tolist()


def test_edits_decisions_and_classes_are_honoured(tmp_path):
    work = make_workspace(tmp_path, images=1, plan=False, stats=False)
    cracks = {c["id"]: c for c in json.loads((work / "projection" / "cracks.json").read_text())["cracks"]}
    at = _point_between(cracks["C003"], 3)
    (work / "review.yaml").write_text(f"""\
reviewer: B. Reviewer
date: 2024-06-03
edits:
  - merge: [C004, C005]
  - split: C003
    at_m: {at}
accepted: [C001]
unsure: [C003.2]
notes:
  C003.1: the lower half is a shrinkage crack
classes:
  C002: {{class: 3, reason: gauge reading 0.8 mm on site}}
""")
    report_workspace(work)
    rows = {r["id"]: r for r in csv.DictReader((work / "report" / "cracks.csv").read_text().splitlines())}
    assert set(rows) == {"C001", "C002", "C003.1", "C003.2", "C004"}
    assert (rows["C001"]["review"], rows["C003.2"]["review"], rows["C002"]["review"]) == ("accept", "unsure", "")
    assert (rows["C002"]["class"], rows["C003.1"]["note"]) == ("3", "the lower half is a shrinkage crack")
    merged_mm = float(rows["C004"]["length_mm"])
    assert merged_mm > cracks["C004"]["length_mm"] + cracks["C005"]["length_mm"]  # and the bridge between them
    halves_mm = float(rows["C003.1"]["length_mm"]) + float(rows["C003.2"]["length_mm"])
    branch = np.asarray(cracks["C003"]["branches"][0]["polyline_m"])
    branch_mm = float(np.linalg.norm(np.diff(branch, axis=0), axis=1).sum() * 1000.0)  # the fixture's length has none
    assert halves_mm == pytest.approx(cracks["C003"]["length_mm"] + branch_mm, abs=0.1)
    text = pdf_text(work / "report" / "report.pdf")
    assert "merge C004, C005 \u2192 C004" in text and "split C003 at" in text and "C003.1, C003.2" in text
    assert "C001 accept" in text and "C003.2 unsure" in text and "unsure, to be checked on site" in text
    assert "class 3 (significant), measured class 2: gauge reading 0.8 mm on site" in text
    assert "C002 \u2013 class 3 (significant" in text and "Inspector's review: accepted." in text
    geo = json.loads((work / "report" / "cracks.geojson").read_text())
    assert {f["properties"]["id"] for f in geo["features"]} == set(rows)
    assert {"C003", "C005"}.isdisjoint(trimesh.load(work / "report" / "model.glb").graph.nodes_geometry)
    # The edited cracks.json is still a towerscan.cracks/1 document.
    edited = load_inputs(work, edit_cracks=apply_review_edits).cracks_doc
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(edited))
    assert_conforms(path)


@pytest.mark.parametrize(("text", "message"), [
    ("edits:\n  - merge: [C001, C999]\n", r"review.yaml:2: edits: merge C001, C999: no crack 'C999' at this edit"),
    ("edits:\n  - merge: [C001]\n", r"review.yaml:2: edits.0.merge.1: missing field"),
    ("edits:\n  - split: C001\n", r"review.yaml:2: edits.0: .*a split needs 'at_m"),
    ("edits:\n  - merge: [C004, C005]\n  - split: C002\n    at_m: [50, 50, 50]\n",
     r"review.yaml:3: edits: split C002: at_m is [0-9.]+ m from the crack's polyline \(at most 0.5 m\)"),
    ("edits:\n  - merge: [C004, C005]\nnotes: {C005: gone}\n",
     r"review.yaml:3: notes: no crack 'C005' in cracks.json after the edits"),
    ("rejected: [C003, C001]\naccepted: [C002, C001]\n", r"review.yaml:2: accepted: 'C001' is also in rejected"),
    ("unsure: [C001]\nrejected: {C001: stain}\n", r"review.yaml:2: rejected: 'C001' is also in .*one decision"),
    ("classes:\n  C001: {class: 5, reason: x}\n", r"review.yaml:2: classes: C001: class 5 is not one of the job's"),
])
def test_edit_and_decision_mistakes_are_one_line_errors(tmp_path, text, message):
    work = make_workspace(tmp_path, images=0, mesh=False, plan=False, stats=False)
    (work / "review.yaml").write_text(text)
    with pytest.raises(UserError, match=message) as caught:
        report_workspace(work)
    assert "\n" not in str(caught.value)


def test_a_review_of_a_crack_whose_geometry_changed_is_flagged(tmp_path):
    """A rerun of the projection keeps C001's id though the crack grew 10 cm: the inspector's acceptance of it is
    printed with a warning under the review; C002, found again as it was, is not flagged."""
    work = make_workspace(tmp_path, images=1, plan=False, stats=False)
    path = work / "projection" / "cracks.json"
    document = json.loads(path.read_text())
    replaced = copy.deepcopy(document["cracks"])
    grown = document["cracks"][0]
    points = np.asarray(grown["polyline_m"])
    step = (points[-1] - points[-2]) / np.linalg.norm(points[-1] - points[-2])
    extension = points[-1] + step * np.linspace(0.01, 0.10, 10)[:, None]
    grown["polyline_m"] = np.vstack([points, extension]).tolist()
    grown["widths_mm"] = grown["widths_mm"] + [grown["widths_mm"][-1]] * 10
    grown["length_mm"] += 100.0
    assign_ids(document["cracks"], [EarlierCracks(RERUN, replaced)], 20.0, 0.5)
    assert [c["id"] for c in document["cracks"]] == [c["id"] for c in replaced]
    path.write_text(json.dumps(document))
    (work / "review.yaml").write_text("reviewer: B. Reviewer\naccepted: [C001, C002]\n")
    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "Changed since the review" in text
    assert "Warning: C001:" in text and "length +100 mm" in text and "Warning: C002" not in text
