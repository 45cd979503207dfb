"""The report of a simulated mission: PDF text and pages, the map's cracks, the exports, edge cases."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image
from pypdf import PdfReader
from scipy import ndimage

from core.workspace import Workspace
from pipeline import stages
from pipeline.chain import STAGES
from pipeline.commands import report_workspace
from pipeline.job import load_job
from pipeline.runner import run_job
from reports.elevation import draw_elevation_map, elevation_figure, mesh_coverage, surface_map
from reports.inputs import load_inputs
from reports.rating import fmt_length, fmt_width, width_classes
from tests.test_report_workspace import GSD_MM, make_workspace


def pdf_text(path: Path) -> str:
    """All text of a PDF with whitespace collapsed (table cells and wrapped lines become one stream)."""
    return re.sub(r"\s+", " ", " ".join(page.extract_text() for page in PdfReader(path).pages))


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    work = make_workspace(tmp_path_factory.mktemp("mission"), stage_options={"joints_m": [3.0, 6.0]})
    return work, report_workspace(work)


def _cracks(work: Path) -> list[dict]:
    return json.loads((work / "projection" / "cracks.json").read_text())["cracks"]


def test_every_crack_and_its_measurements_are_in_the_pdf(mission):
    work, written = mission
    assert [p.name for p in written] == ["report.pdf", "model.glb", "cracks.csv", "cracks.geojson", "stats.json"]
    stats = json.loads((work / "report" / "stats.json").read_text())
    assert stats["schema"] == "towerscan.report-stats/1" and stats["cracks"] == len(_cracks(work))
    assert 0 < stats["glb_triangles"] <= stats["mesh_triangles"]
    assert set(stats["timings_s"]) >= {"map", "pdf", "glb", "exports"}
    text = pdf_text(work / "report" / "report.pdf")
    for crack in _cracks(work):
        assert crack["id"] in text
        assert f"length {fmt_length(crack['length_mm'])}" in text, crack["id"]
        for key in ("max_width_mm", "mean_width_mm"):
            assert re.sub(r"\s+", " ", fmt_width(crack, key, GSD_MM)) in text, (crack["id"], key)
        if not crack.get("below_resolution"):
            assert f"{crack['max_width_mm']:.2f} ± {crack['width_uncertainty_mm']:.2f}" in text
    below = [c for c in _cracks(work) if c.get("below_resolution")]
    assert below and f"< {GSD_MM:.2f} mm (below resolution)" in text
    for field in ("Windpark Noord", "A. Inspector", "Noord Energy BV", "gridcnn-lite 0.1", "Condition: class 4"):
        assert field in text
    for figure in ("0.610 px", "12.3 mm", "Georegistration", "poisson", "Standoff"):
        assert figure in text
    # The projection's method: which incremental mode ran, and what it saved.
    method = re.sub(r"\s+", " ", text)
    assert "SURF matches and USAC homographies" in method
    assert "41,000 of 100,000 (41 %)" in method and "12 (9 by homography, 3 through the mesh)" in method
    assert "18 of 20 matched" in method


def test_pdf_creation_and_modification_dates_are_the_report_date(mission):
    work, _ = mission
    reader = PdfReader(work / "report" / "report.pdf")
    stated = re.search(r"Report date (\d{4}-\d{2}-\d{2})", pdf_text(work / "report" / "report.pdf")).group(1)
    assert reader.metadata.creation_date.date().isoformat() == stated  # not reportlab's invariant 2000-01-01
    assert reader.metadata.modification_date.date().isoformat() == stated


def test_pdf_renders_with_embedded_fonts(mission, tmp_path):
    work, _ = mission
    pdf = work / "report" / "report.pdf"
    reader = PdfReader(pdf)
    if shutil.which("pdftoppm") is None:
        pytest.skip("pdftoppm (poppler-utils) is not installed")
    subprocess.run(["pdftoppm", "-r", "40", "-png", str(pdf), str(tmp_path / "page")], check=True, timeout=120)
    pages = sorted(tmp_path.glob("page-*.png"))
    assert len(pages) == len(reader.pages) >= 6
    for page in pages:
        assert np.asarray(Image.open(page).convert("L")).std() > 1.0, page.name  # nothing blank
    fonts = {}
    for page in reader.pages:
        for font in page["/Resources"].get("/Font", {}).values():
            font = font.get_object()
            descriptor = font.get("/FontDescriptor") or font["/DescendantFonts"][0].get_object()["/FontDescriptor"]
            fonts[str(font["/BaseFont"])] = any(k in descriptor.get_object() for k in ("/FontFile", "/FontFile2"))
    assert fonts and all(fonts.values()), fonts


def _colour_blobs(fig: Figure) -> int:
    """Connected regions of saturated colour in the rendered figure (cracks; text and greys are not)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[..., :3].astype(float)
    saturated = (rgb.max(axis=2) - rgb.min(axis=2)) > 80
    return ndimage.label(ndimage.binary_dilation(saturated, iterations=2))[1]


def test_the_map_draws_one_crack_per_id(mission):
    work, _ = mission
    inputs = load_inputs(work)
    classes = width_classes()
    frame = surface_map(inputs.structure, inputs.plan, inputs.cracks)
    _, artists, _ = elevation_figure(inputs.cracks, classes, GSD_MM, frame, None, [3.0])
    assert sorted(artists) == sorted(c["id"] for c in _cracks(work))
    assert all(len(a.get_segments()) >= 8 for a in artists.values())
    # Rendered: one blob of colour per crack, plus the second piece of a crack drawn across the north seam.
    fig = Figure(figsize=(8, 6), dpi=100)
    draw_elevation_map(fig.add_subplot(1, 1, 1), inputs.cracks, classes, GSD_MM, frame)
    seam = sum(len(frame.to_map(c["polyline_m"])) - 1 for c in inputs.cracks)
    assert seam == 1
    assert _colour_blobs(fig) == len(inputs.cracks) + seam


def test_not_inspected_shading_from_mesh_coverage(tmp_path):
    counts = np.full((10, 36), 3)
    counts[:, :9] = 1  # azimuth 0-90 deg seen once
    coverage = mesh_coverage({"coverage": {"counts": counts.tolist(), "extent": [0, 360, 0, 10]}})
    frame = surface_map(None, None, [])
    fig, artists, _ = elevation_figure([], width_classes(), GSD_MM, frame, coverage, [])
    shade = fig.axes[0].images[0].get_array()
    assert artists == {}
    assert shade[:, :9, 3].min() > 0 and shade[:, 9:, 3].max() == 0


def test_exports_list_the_cracks_with_wgs84_geometry(mission):
    work, _ = mission
    rows = list(csv.DictReader((work / "report" / "cracks.csv").read_text(encoding="utf-8").splitlines()))
    ids = {c["id"] for c in _cracks(work)}
    assert {r["id"] for r in rows} == ids and rows[0]["class"] == "4"
    geo = json.loads((work / "report" / "cracks.geojson").read_text())
    lines = [f for f in geo["features"] if f["geometry"]["type"] == "MultiLineString"]
    assert {f["properties"]["id"] for f in lines} == ids
    lon, lat, alt = lines[0]["geometry"]["coordinates"][0][0]
    assert abs(lat - 52.1) < 1e-3 and abs(lon - 5.2) < 1e-3 and 45.0 < alt < 60.0


def test_box_pier_faces_side_by_side(tmp_path):
    work = make_workspace(tmp_path, kind="box", images=2, stats=False)
    report_workspace(work)
    inputs = load_inputs(work)
    frame = surface_map(inputs.structure, inputs.plan, inputs.cracks)
    assert [face for _, face in frame.face_edges] == ["north", "west", "south", "east"]
    for crack in inputs.cracks:
        (piece,) = frame.to_map(crack["polyline_m"])
        offset = dict((face, x) for x, face in frame.face_edges)[crack["location"]["face"]]
        assert piece[0, 0] == pytest.approx(offset + crack["location"]["u_m"], abs=1e-4)
    assert all(c["id"] in pdf_text(work / "report" / "report.pdf") for c in inputs.cracks)


def test_zero_cracks_says_so(tmp_path):
    work = make_workspace(tmp_path, cracks=[], images=1, plan=False)
    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "No cracks were found" in text and "no cracks found" in text
    assert (work / "report" / "cracks.csv").read_text().count("\n") == 1


def test_missing_optional_inputs_are_named(tmp_path):
    work = make_workspace(tmp_path, images=0, mesh=False, stats=False, plan=False, job=False, origin=False)
    written = report_workspace(work)
    assert [p.name for p in written] == ["report.pdf", "model.glb", "cracks.csv", "stats.json"]
    text = pdf_text(work / "report" / "report.pdf")
    assert "Inputs not available" in text
    for missing in ("job.yaml", "plan.json", "sfm/stats.json", "mesh/", "geodetic origin", "images"):
        assert missing in text, missing
    assert all(c["id"] in text for c in _cracks(work))


def test_cracks_json_is_required(tmp_path):
    from core.errors import UserError

    with pytest.raises(UserError, match=r"projection/cracks.json: not found"):
        report_workspace(tmp_path)


def test_report_runs_as_a_pipeline_stage(tmp_path, monkeypatch):
    work = make_workspace(tmp_path, images=1, mesh=False, plan=False)
    monkeypatch.setattr(stages, "_REGISTRY", {})
    # The workspace holds projection's outputs already; run the report stage on its own.
    stages.register(dataclasses.replace(STAGES["report"], needs=()))
    manifest = run_job(load_job(work / "job.yaml"), Workspace(work))
    assert manifest["stages"]["report"]["state"] == "done"
    assert sorted(manifest["stages"]["report"]["outputs"]) == sorted(
        f"report/{n}" for n in ("report.pdf", "model.glb", "cracks.csv", "cracks.geojson", "stats.json"))


def test_a_long_stats_mapping_stays_one_short_line():
    """A 96-image job's per-image Otsu thresholds once made a table cell taller than the page."""
    from reports.pdf import _text

    thresholds = {"grid": [0.5, 0.3], "otsu": {f"{k:04d}_1.jpg": [0.01, 0.02, 0.03] for k in range(96)}}
    line = _text(thresholds)
    assert len(line) < 400 and "(96 in all)" in line and line.startswith("grid 2: 0.5, 0.3")
    assert ", , " not in line  # one separator before the ellipsis


def test_a_model_that_is_not_metric_gets_no_width_class(tmp_path):
    work = make_workspace(tmp_path)
    stats_path = work / "sfm" / "stats.json"
    stats = json.loads(stats_path.read_text())
    stats["georegistration"]["metric"] = False
    stats_path.write_text(json.dumps(stats))
    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "Condition: not rated" in text and "not metric" in text and "model units" in text
    assert "Condition: class" not in text and "(severe)" not in text
    rows = list(csv.DictReader((work / "report" / "cracks.csv").open()))
    assert rows and {row["class"] for row in rows} == {"0"}


def test_rejected_candidates_are_listed_with_their_reason(tmp_path):
    work = make_workspace(tmp_path)
    stats_path = work / "projection" / "stats.json"
    azimuth = np.radians(np.linspace(10.0, 40.0, 30))
    level = np.stack([2.0 * np.sin(azimuth), 2.0 * np.cos(azimuth), np.full(30, 3.0)], axis=1)
    stats = json.loads(stats_path.read_text()) | {"rejected_candidates": [
        {"polyline_m": level.tolist(), "reason": "joint line", "length_mm": 1047.2}]}
    stats_path.write_text(json.dumps(stats))
    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "Rejected candidates" in text and "joint line 1 1.05 1047" in text
