"""``pair.pdf``: the report of one binocular pair (``towerscan pair``), from its ``cracks.json`` and left image.

One page of facts (the images, the rig, the surface's plane: its distance, tilt and residual), the left
image with every crack drawn and labelled, a table of the cracks, and each crack's width along its length.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import cv2
import numpy as np
from reportlab.lib import colors
from reportlab.lib.styles import ParagraphStyle
from reportlab.lib.units import mm
from reportlab.platypus import Image, KeepTogether, Paragraph, SimpleDocTemplate, Spacer, Table, TableStyle

from core.atomic import atomic_path
from core.errors import UserError
from core.images import imread
from reports.details import width_plot
from reports.pdf import MARGIN, PAGE_H, PAGE_W, TEXT_W, register_fonts
from reports.rating import fmt_mm, width_classes

OVERLAY_MAX_PX = 1600
"""Longest side of the overlay image embedded in the PDF (a 5-MP frame is downscaled to it)."""
CRACK_BGR = (40, 40, 230)


def crack_overlay(image_path: Path, cracks: list[dict[str, Any]]) -> bytes:
    """The left image (downscaled to ``OVERLAY_MAX_PX``) with every crack's skeleton drawn and its id written,
    as JPEG bytes."""
    image = imread(Path(image_path), cv2.IMREAD_COLOR)
    if image is None:
        raise UserError(f"{image_path}: cannot decode the image")
    scale = min(1.0, OVERLAY_MAX_PX / max(image.shape[:2]))
    if scale < 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    thickness = max(1, round(max(image.shape[:2]) / 600))
    for crack in cracks:
        for path in [crack["polyline_px"], *(b["polyline_px"] for b in crack.get("branches", []))]:
            # polyline_px is in COLMAP's convention (pixel centres at +0.5); drawing wants OpenCV's.
            points = np.round((np.asarray(path, dtype=float) - 0.5) * scale * 16).astype(np.int32)
            cv2.polylines(image, [points], False, CRACK_BGR, thickness, cv2.LINE_AA, shift=4)
        x, y = (np.asarray(crack["polyline_px"][0], dtype=float) * scale).astype(int)
        cv2.putText(image, str(crack["id"]), (int(x) + 6, int(y) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thickness,
                    CRACK_BGR, thickness, cv2.LINE_AA)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 88])
    if not ok:
        raise UserError(f"{image_path}: the overlay could not be encoded")
    return encoded.tobytes()


def _facts(document: dict[str, Any]) -> list[tuple[str, str]]:
    surface, rig = document["surface"], document["rig"]
    rms = rig.get("rms_px")
    return [
        ("images", f"{document['images']['left']} (left), {document['images']['right']} (right), "
                   f"{document['image_size'][0]}×{document['image_size'][1]} px"),
        ("rig", f"{rig['path']}: baseline {rig['baseline_m'] * 1000:.1f} mm, "
                f"{'true rig (simulator)' if rms is None else f'calibration RMS {rms:.3f} px'}"),
        ("matches", f"{surface['ratio_matches']} SIFT matches, {surface['matches']} triangulated, "
                    f"{surface['inliers']} on the plane"),
        ("distance to the surface", f"{surface['distance_m']:.3f} m from the left optical centre to the plane, "
                                    f"{surface['axis_distance_m']:.3f} m along its optical axis; "
                                    f"GSD {document['gsd_mm']:.3f} mm/px"),
        ("plane", f"tilt {surface['tilt_deg']:.1f}° from the optical axis, residual {surface['rms_mm']:.2f} mm RMS "
                  f"({'local planes along each crack' if surface['local_planes'] else 'one plane'})"),
        ("cracks", str(len(document["cracks"]))),
    ]


def write_pair_pdf(document: dict[str, Any], left_image: Path, output: Path) -> Path:
    """Write ``pair.pdf`` for a pair's ``cracks.json`` document and its left image; returns ``output``."""
    font, bold = register_fonts()
    body = ParagraphStyle("body", fontName=font, fontSize=8.5, leading=11)
    title = ParagraphStyle("title", fontName=bold, fontSize=15, leading=19, spaceAfter=6)
    heading = ParagraphStyle("heading", fontName=bold, fontSize=11, leading=14, spaceBefore=8, spaceAfter=4)
    grid = [("FONTNAME", (0, 0), (-1, -1), font), ("FONTSIZE", (0, 0), (-1, -1), 8),
            ("VALIGN", (0, 0), (-1, -1), "TOP"), ("GRID", (0, 0), (-1, -1), 0.3, colors.grey)]
    cracks = document["cracks"]
    story: list[Any] = [Paragraph("Binocular crack measurement", title)]
    facts = Table([[Paragraph(escape(k), body), Paragraph(escape(v), body)] for k, v in _facts(document)],
                  colWidths=[38 * mm, TEXT_W - 38 * mm])
    facts.setStyle(TableStyle(grid))
    story += [facts, Spacer(1, 4 * mm)]
    overlay = crack_overlay(left_image, cracks)
    height, width = cv2.imdecode(np.frombuffer(overlay, np.uint8), cv2.IMREAD_GRAYSCALE).shape
    shown_w = TEXT_W
    shown_h = min(shown_w * height / width, PAGE_H * 0.45)
    story.append(Image(io.BytesIO(overlay), width=shown_h * width / height, height=shown_h))
    story.append(Paragraph("Cracks", heading))
    if not cracks:
        story.append(Paragraph("No crack was found in the left image.", body))
    else:
        header = ["id", "length mm", "max width mm", "mean mm", "median mm", "p95 mm", "± mm", "distance m",
                  "orientation"]
        rows = [header] + [[str(c["id"]), f"{c['length_mm']:.1f}",
                            (f"< {fmt_mm(c['width_upper_bound_mm'])}" if c["below_resolution"]
                             else fmt_mm(c["max_width_mm"])),
                            fmt_mm(c["mean_width_mm"]), fmt_mm(c["median_width_mm"]), fmt_mm(c["p95_width_mm"]),
                            fmt_mm(c["width_uncertainty_mm"]), f"{c['distance_m']:.3f}", c["orientation"]]
                           for c in cracks]
        table = Table(rows, repeatRows=1)
        table.setStyle(TableStyle([*grid, ("FONTNAME", (0, 0), (-1, 0), bold)]))
        story.append(table)
        story.append(Paragraph("Widths along each crack", heading))
        classes = width_classes()
        for crack in cracks:
            story.append(KeepTogether([Paragraph(escape(str(crack["id"])), body),
                                       width_plot(crack, classes, font, crack["gsd_mm"], size=(TEXT_W, 110.0))]))
    with atomic_path(Path(output)) as tmp:
        SimpleDocTemplate(str(tmp), pagesize=(PAGE_W, PAGE_H), leftMargin=MARGIN, rightMargin=MARGIN,
                          topMargin=MARGIN, bottomMargin=MARGIN, title="towerscan pair",
                          author="towerscan").build(story)
    return Path(output)
