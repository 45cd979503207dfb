"""The review server's JSON API on a real socket: the token, decisions written to review.yaml and read back by the
report, merges and splits measured anew, bad requests refused without writing anything."""

from __future__ import annotations

import json
import subprocess
import sys
import urllib.error
import urllib.request
from typing import Any

import pytest

from core.workspace import Workspace
from pipeline.commands import report_workspace
from reports.inputs import read_cracks
from reports.review import load_review
from tests.test_report_pdf import pdf_text
from webreview.server import ReviewServer

CONTRACT_KEYS = {"id", "class", "length_mm", "max_width_mm", "mean_width_mm", "width_uncertainty_mm", "confidence",
                 "images", "review"}


def call(server: ReviewServer, path: str, body: Any = None, token: str | None = "header",
         raw: bytes | None = None) -> tuple[int, Any]:
    """(status, JSON or bytes) of one request; ``token``: "header", "query" or None (no token)."""
    host, port = server.server_address[:2]
    url = f"http://{host}:{port}{path}"
    headers = {"Content-Type": "application/json"}
    if token == "header":
        headers["X-Towerscan-Token"] = server.token
    elif token == "query":
        url += ("&" if "?" in url else "?") + f"token={server.token}"
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    request = urllib.request.Request(url, data=data, headers=headers, method="POST" if data is not None else "GET")
    try:
        with urllib.request.urlopen(request, timeout=120) as response:
            status, payload, kind = response.status, response.read(), response.headers["Content-Type"]
    except urllib.error.HTTPError as err:
        status, payload, kind = err.code, err.read(), err.headers["Content-Type"]
    return status, json.loads(payload) if kind == "application/json" else payload


def test_every_request_needs_the_token(served):
    _, server = served
    for path in ("/", "/api/cracks", "/model.glb", "/static/review.js", "/vendor/three/build/three.module.js"):
        status, payload = call(server, path, token=None)
        assert status == 403 and "token" in payload["error"], path
    assert call(server, "/api/review/C001", {"decision": "reject"}, token=None)[0] == 403
    host, port = server.server_address[:2]
    wrong = urllib.request.Request(f"http://{host}:{port}/api/cracks", headers={"X-Towerscan-Token": "guess"})
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(wrong, timeout=10)
    assert refused.value.code == 403
    assert call(server, "/api/cracks", token="query")[0] == 200
    assert call(server, "/vendor/three/build/three.module.js")[0] == 200
    assert call(server, "/vendor/three/package.json")[0] == 404  # only three's build and modules are served
    assert server.url.startswith("http://127.0.0.1:") and f"token={server.token}" in server.url


def test_crack_list_and_detail(served):
    work, server = served
    status, listing = call(server, "/api/cracks")
    assert status == 200
    ids = [c["id"] for c in listing["cracks"]]
    assert ids == [c["id"] for c in read_cracks(Workspace(work).cracks_json)["cracks"]]
    for crack in listing["cracks"]:
        assert set(crack) >= CONTRACT_KEYS and crack["review"] is None
    assert [c["number"] for c in listing["classes"]] == sorted({c["number"] for c in listing["classes"]})
    status, detail = call(server, f"/api/cracks/{ids[0]}")
    assert status == 200 and len(detail["profile"]["s_mm"]) == len(detail["profile"]["width_mm"])
    assert detail["profile"]["s_mm"][-1] == pytest.approx(detail["length_mm"], rel=1e-3)
    crop = detail["crops"][0]
    status, jpeg = call(server, crop["url"])
    assert status == 200 and jpeg[:3] == b"\xff\xd8\xff"
    status, glb = call(server, "/model.glb")
    assert status == 200 and glb[:4] == b"glTF"
    assert call(server, "/api/cracks/C999")[0] == 404


def test_decisions_round_trip_through_review_yaml_and_the_report(served):
    work, server = served
    status, detail = call(server, "/api/review/C002", {"decision": "reject", "note": "formwork edge"})
    assert status == 200 and detail["review"]["decision"] == "reject"
    assert call(server, "/api/review/C001", {"decision": "accept", "note": "gauge 0.4 mm"})[0] == 200
    status, detail = call(server, "/api/review/C003", {"decision": "unsure", "class": 1, "reason": "hairline on site"})
    assert status == 200 and detail["class"] == 1 and detail["review"]["class_reason"] == "hairline on site"
    ids = {c["id"] for c in read_cracks(Workspace(work).cracks_json)["cracks"]}
    review = load_review(work / "review.yaml", ids)
    assert review.decision("C002") == "reject" and review.note("C002") == "formwork edge"
    assert review.decision("C001") == "accept" and review.decision("C003") == "unsure"
    assert review.reviewed_class("C003") == (1, "hairline on site")
    listing = call(server, "/api/cracks")[1]
    assert {c["id"]: (c["review"] or {}).get("decision") for c in listing["cracks"]}["C002"] == "reject"

    status, made = call(server, "/api/report", {})
    assert status == 200 and made["pdf"] == "/report/report.pdf"
    text = pdf_text(work / "report" / "report.pdf")
    assert "Rejected on review" in text and "formwork edge" in text and "hairline on site" in text
    status, pdf = call(server, made["pdf"])
    assert status == 200 and pdf[:5] == b"%PDF-"

    assert call(server, "/api/review/C002", {"decision": None})[0] == 200  # cleared
    assert load_review(work / "review.yaml", ids).decision("C002") is None


@pytest.mark.parametrize(("body", "reason"), [
    ({"decision": "maybe"}, "decision must be one of"),
    ({"note": "no decision"}, "missing decision"),
    ({"decision": "accept", "colour": "red"}, "unknown key 'colour'"),
    ({"decision": "accept", "class": 2}, "needs its reason"),
    ({"decision": "accept", "class": 42, "reason": "x"}, "class must be one of"),
    (["accept"], "must be a JSON object"),
])
def test_bad_decisions_are_400_and_write_nothing(served, body, reason):
    work, server = served
    status, payload = call(server, "/api/review/C001", body)
    assert status == 400 and reason in payload["error"] and "\n" not in payload["error"]
    assert not (work / "review.yaml").exists()


def test_bad_requests(served):
    work, server = served
    status, payload = call(server, "/api/review/C001", raw=b"{not json")
    assert status == 400 and "not JSON" in payload["error"]
    assert call(server, "/api/review/C404", {"decision": "accept"})[0] == 404
    assert call(server, "/api/merge", {"ids": ["C001", "C001"]})[0] == 400
    assert call(server, "/api/merge", {"ids": ["C001", "C404"]})[0] == 404
    assert call(server, "/api/split", {"id": "C001", "at_m": [0, 0]})[0] == 400
    assert call(server, "/api/nothing", {})[0] == 404
    assert not (work / "review.yaml").exists()


def test_merge_and_split_are_measured_and_reviewable(served):
    work, server = served
    before = {c["id"]: c for c in call(server, "/api/cracks")[1]["cracks"]}
    assert call(server, "/api/review/C004", {"decision": "accept"})[0] == 200
    status, listing = call(server, "/api/merge", {"ids": ["C003", "C004"]})
    assert status == 200
    after = {c["id"]: c for c in listing["cracks"]}
    assert "C004" not in after and after["C003"]["merged_from"] == ["C003", "C004"]
    assert after["C003"]["length_mm"] > before["C003"]["length_mm"] + before["C004"]["length_mm"] - 1.0

    polyline = before["C001"]["polyline_m"]
    middle = polyline[len(polyline) // 2]
    status, listing = call(server, "/api/split", {"id": "C001", "at_m": middle})
    assert status == 200
    pieces = {c["id"]: c for c in listing["cracks"] if c["id"].startswith("C001.")}
    assert set(pieces) == {"C001.1", "C001.2"}
    assert sum(p["length_mm"] for p in pieces.values()) == pytest.approx(before["C001"]["length_mm"], rel=0.01)
    assert call(server, "/api/review/C001.2", {"decision": "reject", "note": "joint"})[0] == 200

    written = (work / "review.yaml").read_bytes()
    status, payload = call(server, "/api/split", {"id": "C002", "at_m": [500.0, 500.0, 500.0]})
    assert status == 400 and "review.yaml" in payload["error"]
    assert (work / "review.yaml").read_bytes() == written  # the refused edit wrote nothing

    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "C001.1" in text and "C003" in text
    assert "C004" not in text.replace("C003, C004", "")  # only as a merged crack's origin, if at all


def test_review_command_errors_are_one_line(tmp_path):
    result = subprocess.run([sys.executable, "-m", "cli", "review", "-w", str(tmp_path / "none"), "--port", "0"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip().endswith("cracks.json: not found; run the projection stage first")
    assert len(result.stderr.strip().splitlines()) == 1
