"""``report.pdf``: the condition report an owner files (reportlab platypus, A4).

Sections: cover; summary with the condition rating; elevation map; 3D views; crack table
(most severe first); inspector's review; comparison with the previous inspection; one
detail block per crack; method and quality. Fonts are DejaVu Sans, embedded (subset), when
the system has it, else the PDF standard fonts. The document is written with reportlab's
``invariant`` mode, so the same inputs give the same bytes on the same day.
"""

from __future__ import annotations

import io
import platform
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, date, datetime
from importlib import metadata
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

from reportlab.lib import colors
from reportlab.lib.enums import TA_CENTER
from reportlab.lib.pagesizes import A4
from reportlab.lib.styles import ParagraphStyle
from reportlab.lib.units import mm
from reportlab.pdfbase import pdfmetrics
from reportlab.pdfbase.ttfonts import TTFont
from reportlab.platypus import (
    BaseDocTemplate,
    CondPageBreak,
    Flowable,
    Frame,
    Image,
    KeepTogether,
    PageBreak,
    PageTemplate,
    Paragraph,
    Spacer,
    Table,
    TableStyle,
)
from reportlab.platypus.tableofcontents import TableOfContents
from tqdm import tqdm

from core import __version__
from core.atomic import atomic_path
from geometry.specs import BoxSpec, FrustumSpec
from reports.compare import Change, counts
from reports.details import crack_crops, width_plot
from reports.inputs import ReportInputs
from reports.rating import WidthClass, crack_class, fmt_length, fmt_mm, fmt_width, resolution_statement
from reports.review import ReviewEdit

FONT_DIR = Path("/usr/share/fonts/truetype/dejavu")
PAGE_W, PAGE_H = A4
MARGIN = 18 * mm
TEXT_W = PAGE_W - 2 * MARGIN
DASH = "\u2013"
ELLIPSIS = ", \u2026"
"""Printed where a figure is not available."""


def register_fonts() -> tuple[str, str]:
    """(regular, bold) font names: DejaVu Sans registered for embedding if present, else Helvetica."""
    regular, bold = FONT_DIR / "DejaVuSans.ttf", FONT_DIR / "DejaVuSans-Bold.ttf"
    if not (regular.is_file() and bold.is_file()):
        return "Helvetica", "Helvetica-Bold"
    if "DejaVuSans" not in pdfmetrics.getRegisteredFontNames():
        pdfmetrics.registerFont(TTFont("DejaVuSans", str(regular)))
        pdfmetrics.registerFont(TTFont("DejaVuSans-Bold", str(bold)))
        pdfmetrics.registerFontFamily("DejaVuSans", normal="DejaVuSans", bold="DejaVuSans-Bold",
                                      italic="DejaVuSans", boldItalic="DejaVuSans-Bold")
    return "DejaVuSans", "DejaVuSans-Bold"


@dataclass
class ReportContent:
    """What the stage prepared for the document: sorted cracks, figures, comparison, settings."""

    inputs: ReportInputs
    classes: list[WidthClass]
    cracks: list[dict[str, Any]]
    map_png: bytes
    map_note: str
    map_drawn: int
    views_png: bytes | None
    changes: list[Change] | None
    crops_per_crack: int
    tolerances_text: str
    report_date: date = field(default_factory=lambda: datetime.now(UTC).date())
    """The date the report states, on its cover and in the PDF's creation and modification dates."""


class _Styles:
    def __init__(self, font: str, bold: str) -> None:
        self.font, self.bold = font, bold
        base = ParagraphStyle("body", fontName=font, fontSize=9, leading=12)
        self.body = base
        self.small = ParagraphStyle("small", parent=base, fontSize=7.5, leading=9.5)
        self.cell = ParagraphStyle("cell", parent=base, fontSize=7, leading=8.5)
        self.cell_bold = ParagraphStyle("cellb", parent=self.cell, fontName=bold)
        self.h1 = ParagraphStyle("h1", parent=base, fontName=bold, fontSize=15, leading=19, spaceBefore=4,
                                 spaceAfter=8, textColor=colors.HexColor("#1f3a5f"))
        self.h2 = ParagraphStyle("h2", parent=base, fontName=bold, fontSize=11, leading=14, spaceBefore=8,
                                 spaceAfter=4, textColor=colors.HexColor("#1f3a5f"))
        self.title = ParagraphStyle("title", parent=base, fontName=bold, fontSize=24, leading=30,
                                    textColor=colors.HexColor("#1f3a5f"))
        self.caption = ParagraphStyle("caption", parent=base, fontSize=7.5, leading=9.5,
                                      textColor=colors.HexColor("#444444"))
        self.centre = ParagraphStyle("centre", parent=base, alignment=TA_CENTER, fontName=bold, fontSize=12,
                                     leading=15, textColor=colors.white)


class _Document(BaseDocTemplate):
    """A4 with a running header and a page number; h1 headings feed the table of contents."""

    def __init__(self, path: Path, title: str, styles: _Styles, report_date: date) -> None:
        self.report_date = report_date
        super().__init__(str(path), pagesize=A4, leftMargin=MARGIN, rightMargin=MARGIN, topMargin=MARGIN + 4 * mm,
                         bottomMargin=MARGIN, title=title, author="towerscan", creator=f"towerscan {__version__}",
                         invariant=True, initialFontName=styles.font, initialFontSize=9)
        self.styles_ = styles
        self.heading_text = title
        frame = Frame(MARGIN, MARGIN, TEXT_W, PAGE_H - 2 * MARGIN - 4 * mm, id="body")
        self.addPageTemplates([PageTemplate("page", [frame], onPage=self._decorate)])

    def beforeDocument(self) -> None:  # noqa: N802  (reportlab's hook, called once the canvas exists)
        # Invariant mode keeps the bytes reproducible but stamps 2000-01-01: the PDF's CreationDate and
        # ModDate are the report's own date instead (midnight UTC, so one day's reruns stay identical).
        stamp = f"D:{self.report_date:%Y%m%d}000000+00'00'"
        self.canv.setDateFormatter(lambda *_: stamp)

    def _decorate(self, canvas: Any, doc: Any) -> None:
        canvas.saveState()
        canvas.setFont(self.styles_.font, 7)
        canvas.setFillColor(colors.HexColor("#666666"))
        canvas.drawString(MARGIN, PAGE_H - MARGIN + 2 * mm, self.heading_text)
        canvas.drawRightString(PAGE_W - MARGIN, PAGE_H - MARGIN + 2 * mm, f"towerscan {__version__}")
        canvas.line(MARGIN, PAGE_H - MARGIN + 1 * mm, PAGE_W - MARGIN, PAGE_H - MARGIN + 1 * mm)
        canvas.drawRightString(PAGE_W - MARGIN, MARGIN - 6 * mm, f"page {doc.page}")
        canvas.restoreState()

    def afterFlowable(self, flowable: Flowable) -> None:  # noqa: N802 - reportlab's hook name
        if isinstance(flowable, Paragraph) and flowable.style.name == "h1":
            self.notify("TOCEntry", (0, flowable.getPlainText(), self.page))


def _p(text: str, style: ParagraphStyle) -> Paragraph:
    return Paragraph(escape(text), style)


def _png(data: bytes, width: float, max_height: float) -> Image:
    image = Image(io.BytesIO(data))
    scale = min(width / image.imageWidth, max_height / image.imageHeight)
    image.drawWidth, image.drawHeight = image.imageWidth * scale, image.imageHeight * scale
    return image


def _grid(rows: list[list[Any]], widths: list[float], styles: _Styles, header: bool = True,
          extra: list[tuple] | None = None) -> Table:
    """A table of paragraphs (strings are wrapped in cell paragraphs), header row shaded and repeated."""
    cells = [[c if isinstance(c, Flowable) else _p(str(c), styles.cell_bold if header and r == 0 else styles.cell)
              for c in row] for r, row in enumerate(rows)]
    table = Table(cells, colWidths=widths, repeatRows=1 if header else 0)
    style = [("FONTNAME", (0, 0), (-1, -1), styles.font), ("VALIGN", (0, 0), (-1, -1), "TOP"),
             ("GRID", (0, 0), (-1, -1), 0.25, colors.HexColor("#bbbbbb")),
             ("LEFTPADDING", (0, 0), (-1, -1), 3), ("RIGHTPADDING", (0, 0), (-1, -1), 3),
             ("TOPPADDING", (0, 0), (-1, -1), 1.5), ("BOTTOMPADDING", (0, 0), (-1, -1), 1.5)]
    if header:
        style.append(("BACKGROUND", (0, 0), (-1, 0), colors.HexColor("#e4eaf2")))
    table.setStyle(TableStyle(style + (extra or [])))
    return table


def _fields(rows: list[tuple[str, str]], styles: _Styles, key_width: float = 45 * mm) -> Table:
    return _grid([[k, v] for k, v in rows], [key_width, TEXT_W - key_width], styles, header=False,
                 extra=[("BACKGROUND", (0, 0), (0, -1), colors.HexColor("#f2f4f7"))])


def describe_structure(spec: Any) -> str:
    """One line describing the structure's shape and size."""
    if spec is None:
        return "not given"
    if isinstance(spec, BoxSpec):
        turn = f", rotated {spec.rotation_deg:g}\u00b0" if spec.rotation_deg else ""
        return f"box pier {spec.width_m:g} \u00d7 {spec.depth_m:g} m, {spec.height_m:g} m high{turn}"
    if isinstance(spec, FrustumSpec):
        return (f"tapered tower (frustum), {spec.height_m:g} m high, radius {spec.base_radius_m:g} m at the base, "
                f"{spec.top_radius_m:g} m at the top")
    return f"cylindrical tower, {spec.height_m:g} m high, radius {spec.base_radius_m:g} m"


def location_text(crack: dict[str, Any]) -> str:
    """Where a crack is, in surface coordinates."""
    loc = crack["location"]
    if "face" in loc:
        return f"{loc['face']} face, u {float(loc['u_m']):.2f} m, h {float(loc['height_m']):.2f} m"
    return f"az {float(loc['azimuth_deg']):.1f}\u00b0, h {float(loc['height_m']):.2f} m"


def _model_name(inputs: ReportInputs) -> str:
    model = (inputs.segmentation_stats or {}).get("model")
    if model is None:
        for crack in inputs.cracks:
            features = next((inputs.features(i) for i in crack.get("images", []) if inputs.features_path(i)), None)
            if features is not None:
                model = features.get("model")
                break
    if isinstance(model, dict):
        return " ".join(str(model[k]) for k in ("name", "version") if k in model) or "unknown"
    return str(model) if model else "unknown (no segmentation outputs)"


def _versions() -> str:
    parts = [f"towerscan {__version__}", f"Python {platform.python_version()}"]
    for package in ("numpy", "trimesh", "matplotlib", "reportlab"):
        try:
            parts.append(f"{package} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            continue
    return ", ".join(parts)


def _rating_box(worst: WidthClass | None, styles: _Styles) -> Table:
    if worst is None:
        text, colour = "Condition: no cracks found in the inspected region", "#2e9d4e"
    elif worst.number == 0:
        text, colour = ("Condition: not rated – the model is not metric, so lengths and widths are in model "
                        "units (printed as mm), not millimetres"), worst.colour
    else:
        text, colour = f"Condition: class {worst.number} ({worst.name}) \u2013 widest crack {worst.label}", worst.colour
    table = Table([[_p(text, styles.centre)]], colWidths=[TEXT_W])
    table.setStyle(TableStyle([("FONTNAME", (0, 0), (-1, -1), styles.font),
                               ("BACKGROUND", (0, 0), (-1, -1), colors.HexColor(colour)),
                               ("TOPPADDING", (0, 0), (-1, -1), 8), ("BOTTOMPADDING", (0, 0), (-1, -1), 8)]))
    return table


def _worst(content: ReportContent) -> WidthClass | None:
    gsd = content.inputs.gsd_mm
    return max((crack_class(c, content.classes, gsd) for c in content.cracks), key=lambda c: c.number, default=None)


DECISION_WORDS = {"accept": "accepted", "unsure": "unsure, to be checked on site", "reject": "rejected"}
"""The inspector's decisions as printed (``reports.review.Decision``)."""


def _inspector_class(content: ReportContent, crack_id: str) -> str | None:
    """The inspector's class of a crack as printed, with the measured one and the reason; None: not classed."""
    inputs = content.inputs
    reviewed = inputs.review.reviewed_class(crack_id)
    if reviewed is None:
        return None
    number, reason = reviewed
    cls = next((c for c in content.classes if c.number == number), None)
    # all_cracks are cracks.json's records, without the review's class: their class is the measured one.
    measured = crack_class(next(c for c in inputs.all_cracks if c["id"] == crack_id), content.classes, inputs.gsd_mm)
    name = f"class {number}" + (f" ({cls.name})" if cls is not None else " (not applied: the model is not metric)")
    return f"{name}, measured class {measured.number}: {reason or DASH}"


def _review_line(content: ReportContent, crack_id: str) -> str | None:
    """The inspector's decision and class of a crack in one line, for its detail block; None: neither."""
    review = content.inputs.review
    decision = review.decision(crack_id)
    inspector_class = _inspector_class(content, crack_id)
    parts = [DECISION_WORDS[decision]] if decision else []
    if inspector_class:
        parts.append(f"inspector's {inspector_class}")
    return f"Inspector's review: {'; '.join(parts)}." if parts else None


def _resolution(content: ReportContent) -> str:
    """:func:`reports.rating.resolution_statement` for this job: its floor and GSD, its standoff where planned."""
    inputs = content.inputs
    standoff_m = inputs.plan.derived.standoff_m if inputs.plan is not None else None
    return resolution_statement(content.classes, inputs.width_floor_mm, inputs.gsd_mm, standoff_m)


def _cover(content: ReportContent, s: _Styles) -> list[Flowable]:
    inputs = content.inputs
    spec = inputs.report_spec
    job_name = inputs.job.name if inputs.job is not None else inputs.workspace.root.name
    review = inputs.review.spec
    rows = [("Structure", f"{job_name}: {describe_structure(inputs.structure)}"),
            ("Site", spec.site or "\u2013"), ("Client", spec.client or "\u2013"),
            ("Inspector", spec.inspector or "\u2013"),
            ("Inspection date", inputs.inspection_date or "\u2013 (no flight log)"),
            ("Report date", content.report_date.isoformat()),
            ("Reviewed by", f"{review.reviewer or DASH}, {review.date.isoformat() if review.date else DASH}"
             if inputs.review.path else "not reviewed (no review.yaml)"),
            ("Geodetic origin", (f"lat {inputs.origin['lat']:.7f}\u00b0, lon {inputs.origin['lon']:.7f}\u00b0, "
                                 f"{inputs.origin['alt_m']:.2f} m ellipsoidal") if inputs.origin else "\u2013"),
            ("Segmentation model", _model_name(inputs)), ("Software", _versions()),
            ("Workspace", str(inputs.workspace.root))]
    if inputs.metric and inputs.width_floor_mm:
        rows.insert(1, ("Width resolution", _resolution(content)))
    toc = TableOfContents()
    toc.levelStyles = [ParagraphStyle("toc", fontName=s.font, fontSize=9, leading=13)]
    toc.tableStyle = TableStyle([("FONTNAME", (0, 0), (-1, -1), s.font), ("VALIGN", (0, 0), (-1, -1), "TOP"),
                                 ("LEFTPADDING", (0, 0), (-1, -1), 0), ("RIGHTPADDING", (0, 0), (-1, -1), 0)])
    return [Spacer(1, 30 * mm), _p("Crack condition report", s.title), Spacer(1, 3 * mm),
            _p(f"{job_name} \u2013 {describe_structure(inputs.structure)}", s.h2), Spacer(1, 8 * mm),
            _rating_box(_worst(content), s), Spacer(1, 8 * mm), _fields(rows, s), Spacer(1, 10 * mm),
            _p("Contents", s.h2), toc, PageBreak()]


def _summary(content: ReportContent, s: _Styles) -> list[Flowable]:
    inputs, gsd = content.inputs, content.inputs.gsd_mm
    cracks = content.cracks
    story: list[Flowable] = [_p("Summary", s.h1)]
    if not cracks:
        story.append(_p("No cracks were found in the inspected region"
                        + (" (after the inspector's review)." if inputs.rejected else "."), s.body))
    total = sum(float(c["length_mm"]) for c in cracks)
    resolved = [c for c in cracks if not c.get("below_resolution")]
    widest = max(resolved, key=lambda c: float(c["max_width_mm"]), default=None)
    below = len(cracks) - len(resolved)
    rows = [("Cracks reported", f"{len(cracks)}" + (f" ({len(inputs.rejected)} rejected on review)"
                                                     if inputs.rejected else "")),
            ("Total length", f"{total / 1000:.2f} m ({fmt_length(total)})"),
            ("Maximum width", (f"{fmt_width(widest, 'max_width_mm', gsd)} (crack {widest['id']})" if widest
                               else "\u2013")),
            ("Below resolution", f"{below} crack(s) narrower than this flight resolves "
                                 f"({fmt_mm(inputs.width_floor_mm)} mm): width shown as < that bound and rated by "
                                 f"it" if below else "none"),
            ("Ground sampling distance", f"{fmt_mm(gsd, 3)} mm per pixel" if gsd else "\u2013")]
    if not inputs.metric:
        rows.insert(0, ("Scale", "NOT metric: the georegistration did not fix the model's scale (sfm/stats.json), "
                                 "so every length and width here is in model units \u00d7 1000, printed as mm; no "
                                 "width class is given"))
    story += [_fields(rows, s), Spacer(1, 4 * mm), _p("Condition rating by width class", s.h2)]
    table = [["Class", "Max. width", "Cracks", "Length (m)", "Recommendation"]]
    style = []
    for index, cls in enumerate(content.classes, start=1):
        members = [c for c in cracks if crack_class(c, content.classes, gsd).number == cls.number]
        table.append([f"{cls.number} \u2013 {cls.name}", cls.label, str(len(members)),
                      f"{sum(float(c['length_mm']) for c in members) / 1000:.2f}", cls.recommendation])
        style.append(("LINEBEFORE", (0, index), (0, index), 4, colors.HexColor(cls.colour)))
    story.append(_grid(table, [28 * mm, 22 * mm, 14 * mm, 17 * mm, TEXT_W - 81 * mm], s, extra=style))
    story.append(_p("The structure is rated by its widest crack. Recommendations are the usual guidance for "
                    "reinforced concrete; the owner's maintenance manual and a structural engineer decide.",
                    s.caption))
    if content.changes is not None:
        tally = counts(content.changes)
        story += [_p("Since the previous inspection", s.h2),
                  _p(", ".join(f"{n} {status}" for status, n in tally.items()) + ".", s.body)]
    if inputs.missing:
        story += [_p("Inputs not available", s.h2),
                  _p("The report was produced without these inputs; the sections named are incomplete:", s.small)]
        story += [_p(f"\u2022 {line}", s.small) for line in inputs.missing]
    story.append(PageBreak())
    return story


def _figures(content: ReportContent, s: _Styles) -> list[Flowable]:
    story: list[Flowable] = [_p("Elevation map", s.h1),
                             _png(content.map_png, TEXT_W, PAGE_H - 2 * MARGIN - 40 * mm),
                             _p(f"The structure's surface unrolled, {content.map_note}. {content.map_drawn} "
                                f"crack(s) drawn, coloured by the reported width along them (line widths are "
                                f"symbolic).", s.caption), PageBreak()]
    if content.views_png is not None:
        story += [_p("3D views", s.h1), _png(content.views_png, TEXT_W, 120 * mm),
                  _p("The mesh with the cracks coloured by class; each view shows the cracks on its side.",
                     s.caption)]
    return story


def _crack_table(content: ReportContent, s: _Styles) -> list[Flowable]:
    gsd = content.inputs.gsd_mm
    story: list[Flowable] = [CondPageBreak(60 * mm), _p("Cracks, most severe first", s.h1)]
    if not content.cracks:
        return [*story, _p("No cracks to list.", s.body)]
    rows = [["ID", "Class", "Location", "Length (mm)", "Max. width (mm)", "Mean width (mm)", "Orien\u00adtation",
             "Images", "Conf."]]
    style = []
    review = content.inputs.review
    for index, crack in enumerate(content.cracks, start=1):
        cls = crack_class(crack, content.classes, gsd)
        images = crack.get("images", [])
        decision = review.decision(crack["id"])
        rows.append([f"{crack['id']} {decision}" if decision else crack["id"],
                     f"{cls.number}*" if "review_class" in crack else str(cls.number), location_text(crack),
                     f"{float(crack['length_mm']):.0f}",
                     fmt_width(crack, "max_width_mm", gsd).removesuffix(" mm"),
                     fmt_width(crack, "mean_width_mm", gsd).removesuffix(" mm"), crack["orientation"],
                     str(len(images)), fmt_mm(crack.get("confidence"))])
        style.append(("LINEBEFORE", (0, index), (0, index), 3, colors.HexColor(cls.colour)))
    widths = [16 * mm, 10 * mm, 34 * mm, 15 * mm, 26 * mm, 26 * mm, 17 * mm, 14 * mm]
    story.append(_grid(rows, [*widths, TEXT_W - sum(widths)], s, extra=style))
    story.append(_p("Widths are given with their uncertainty (\u00b1, one standard deviation as projection reports "
                    "it). Location: azimuth clockwise from north, or face and distance from its left edge seen "
                    "from outside; h is the height above the base. Accept, unsure: the inspector's decision; "
                    "class*: the inspector's class, with the reason under Inspector's review.", s.caption))
    return story


def _review(content: ReportContent, s: _Styles) -> list[Flowable]:
    inputs = content.inputs
    if inputs.review.path is None:
        return []
    spec = inputs.review.spec
    story: list[Flowable] = [CondPageBreak(50 * mm), _p("Inspector's review", s.h1),
                             _p(f"Reviewer: {spec.reviewer or DASH}; date: "
                                f"{spec.date.isoformat() if spec.date else DASH}; file: {inputs.review.path.name}.",
                                s.body)]
    if inputs.changed_under_review:
        story.append(_p("Changed since the review: the projection found these cracks again, under their ids, with "
                        "a geometry beyond its tolerance of the one reviewed. The review's word on them is applied "
                        "below; check it again:", s.body))
        story += [_p(f"\u2022 Warning: {_changed_text(crack)}", s.small) for crack in inputs.changed_under_review]
    if inputs.rejected:
        story.append(_p("Rejected on review (left out of the map, the table, the model and the exports):", s.h2))
        rows = [["ID", "Location", "Length (mm)", "Max. width (mm)", "Reason"]]
        for crack, reason in inputs.rejected:
            rows.append([crack["id"], location_text(crack), f"{float(crack['length_mm']):.0f}",
                         fmt_width(crack, "max_width_mm", inputs.gsd_mm).removesuffix(" mm"), reason or "\u2013"])
        story.append(_grid(rows, [20 * mm, 40 * mm, 20 * mm, 28 * mm, TEXT_W - 108 * mm], s))
    if spec.edits:
        story.append(_p("Edits (applied first, in order; the merged and split cracks are measured anew):", s.h2))
        story += [_p(f"\u2022 {_edit_text(edit)}", s.small) for edit in spec.edits]
    reviewed = [c["id"] for c in content.cracks
                if inputs.review.decision(c["id"]) or c["id"] in spec.notes or c["id"] in spec.classes]
    if reviewed:
        story.append(_p("Decisions, classes and notes", s.h2))
        rows = [["ID", "Decision", "Inspector's class", "Note"]]
        for crack_id in reviewed:
            decision = inputs.review.decision(crack_id)
            rows.append([crack_id, DECISION_WORDS[decision] if decision else DASH,
                         _inspector_class(content, crack_id) or DASH, spec.notes.get(crack_id) or DASH])
        story.append(_grid(rows, [20 * mm, 28 * mm, 60 * mm, TEXT_W - 108 * mm], s))
    return story


def _changed_text(crack: dict[str, Any]) -> str:
    """A reviewed crack whose geometry changed, as printed: how much of it overlaps the reviewed one, and its
    change of length."""
    match = crack["id_match"]
    return (f"{crack['id']}: {100.0 * float(match['overlap']):.0f} % overlap with the reviewed crack, length "
            f"{float(match['length_change_mm']):+.0f} mm.")


def _edit_text(edit: ReviewEdit) -> str:
    """An edit of the review as printed: what it did and the ids it made."""
    if edit.merge is not None:
        return f"{edit.describe()} \u2192 {edit.merge[0]}"
    x, y, z = edit.at_m
    return f"{edit.describe()} at ({x:.2f}, {y:.2f}, {z:.2f}) m \u2192 {edit.split}.1, {edit.split}.2"


def _signed(value: float | None, decimals: int) -> str:
    return "\u2013" if value is None else f"{value:+.{decimals}f}"


def _comparison(content: ReportContent, s: _Styles) -> list[Flowable]:
    if content.changes is None:
        return []
    inputs = content.inputs
    story: list[Flowable] = [CondPageBreak(60 * mm), _p("Comparison with the previous inspection", s.h1),
                             _p(f"Previous: {inputs.previous_path}. {content.tolerances_text}", s.small)]
    rows = [["Status", "ID now", "ID before", "Length now (mm)", "\u0394 length (mm)", "Max. width now (mm)",
             "\u0394 width (mm)", "Distance (mm)"]]
    order = {"grown": 0, "new": 1, "unchanged": 2, "not found again": 3}
    for change in sorted(content.changes, key=lambda c: order[c.status]):
        now, before = change.current, change.previous
        rows.append([change.status, now["id"] if now else "\u2013", before["id"] if before else "\u2013",
                     f"{float(now['length_mm']):.0f}" if now else "\u2013", _signed(change.length_change_mm, 0),
                     fmt_mm(now["max_width_mm"]) if now else "\u2013", _signed(change.width_change_mm, 2),
                     f"{change.distance_m * 1000:.0f}" if change.distance_m is not None else "\u2013"])
    story.append(_grid(rows, [22 * mm, 18 * mm, 18 * mm, 22 * mm, 20 * mm, 26 * mm, 20 * mm, TEXT_W - 146 * mm], s))
    return story


def _detail_block(content: ReportContent, crack: dict[str, Any], s: _Styles) -> Flowable:
    inputs, gsd = content.inputs, content.inputs.gsd_mm
    cls = crack_class(crack, content.classes, gsd)
    facts = (f"Location {location_text(crack)}; length {fmt_length(float(crack['length_mm']))}; "
             f"max. width {fmt_width(crack, 'max_width_mm', gsd)}; mean width {fmt_width(crack, 'mean_width_mm', gsd)}"
             f"; median {fmt_width(crack, 'median_width_mm', gsd, False) if 'median_width_mm' in crack else DASH}"
             f"; p95 {fmt_width(crack, 'p95_width_mm', gsd, False) if 'p95_width_mm' in crack else DASH}"
             f"; area {fmt_mm(crack.get('area_mm2'), 0)} mm\u00b2; {crack['orientation']}"
             f"{' with ' + str(len(crack['branches'])) + ' branch(es)' if crack.get('branches') else ''}; "
             f"confidence {fmt_mm(crack.get('confidence'))}; seen in {len(crack.get('images', []))} image(s)"
             f"{': ' + ', '.join(crack['images']) if crack.get('images') else ''}.")
    parts: list[Flowable] = [_p(f"{crack['id']} \u2013 class {cls.number} ({cls.name}, {cls.label})", s.h2),
                             _p(facts, s.small)]
    review_line = _review_line(content, crack["id"])
    if review_line:
        parts.append(_p(review_line, s.small))
    note = inputs.review.note(crack["id"])
    if note:
        parts.append(_p(f"Inspector's note: {note}", s.small))
    plot = width_plot(crack, content.classes, s.font, gsd, size=(200.0, 110.0))
    crops = crack_crops(inputs, crack, content.crops_per_crack)
    cells: list[Flowable] = [plot]
    captions: list[Flowable] = [_p("Width along the crack; dashed: class bounds", s.caption)]
    for data, caption in crops:
        cells.append(_png(data, 135.0, 110.0))
        captions.append(_p(caption, s.caption))
    if not crops:
        cells.append(_p("No image crop: " + ("the crack's images are not at hand." if crack.get("images")
                                             else "no images listed for this crack."), s.caption))
        captions.append(Spacer(1, 1))
    widths = [205.0] + [(TEXT_W - 205.0) / max(len(cells) - 1, 1)] * (len(cells) - 1)
    table = Table([cells, captions], colWidths=widths)
    table.setStyle(TableStyle([("FONTNAME", (0, 0), (-1, -1), s.font), ("VALIGN", (0, 0), (-1, -1), "TOP"),
                               ("LEFTPADDING", (0, 0), (-1, -1), 2),
                               ("RIGHTPADDING", (0, 0), (-1, -1), 2)]))
    parts += [table, Spacer(1, 3 * mm)]
    return KeepTogether(parts)


def _details(content: ReportContent, s: _Styles) -> list[Flowable]:
    if not content.cracks:
        return []
    story: list[Flowable] = [PageBreak(), _p("Crack details", s.h1)]
    for crack in tqdm(content.cracks, desc="report: crack details", unit="crack", disable=None, leave=False):
        story.append(_detail_block(content, crack, s))
    return story


def _rows(doc: dict[str, Any] | None, fields: list[tuple[str, str, Callable[[Any], str]]]) -> list[tuple[str, str]]:
    if doc is None:
        return []
    return [(label, render(doc[key])) for key, label, render in fields if doc.get(key) is not None]


def _num(decimals: int, unit: str = "") -> Callable[[Any], str]:
    return lambda v: f"{float(v):.{decimals}f}{unit}"


SHOWN_ENTRIES = 8
"""Entries of a stats list or mapping a report cell shows (:func:`_text`)."""


def _text(value: Any) -> str:
    """A stats value as one line: lists and mappings show their first ``SHOWN_ENTRIES`` entries (a
    96-image job's per-image Otsu thresholds made a table cell taller than the page, and reportlab
    cannot split one)."""
    if isinstance(value, dict):
        items = list(value.items())
        shown = ", ".join(f"{k} {_text(v)}" for k, v in items[:SHOWN_ENTRIES])
        return shown + (f"{ELLIPSIS} ({len(items)} in all)" if len(items) > SHOWN_ENTRIES else "")
    if isinstance(value, list):
        more = ELLIPSIS if len(value) > SHOWN_ENTRIES else ""
        return f"{len(value)}" + (f": {', '.join(map(str, value[:SHOWN_ENTRIES]))}{more}" if value else "")
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _timings(*docs: dict[str, Any] | None) -> str:
    total = 0.0
    for doc in docs:
        for value in (doc or {}).get("timings_s", {}).values():
            if isinstance(value, int | float):
                total += float(value)
    return f"{total / 60:.1f} min of processing in the stages that report timings"


def _rejected_table(rejected: list[dict[str, Any]], s: _Styles) -> list[Flowable]:
    """What the projection's filters discarded, by reason (drawn faint and dotted on the elevation map)."""
    if not rejected:
        return []
    reasons: dict[str, list[float]] = {}
    for candidate in rejected:
        reasons.setdefault(str(candidate["reason"]), []).append(float(candidate.get("length_mm", 0.0)))
    table = [["Reason", "Candidates", "Length (m)", "Longest (mm)"]]
    table += [[reason, str(len(lengths)), f"{sum(lengths) / 1000:.2f}", f"{max(lengths):.0f}"]
              for reason, lengths in sorted(reasons.items())]
    return [_p("Rejected candidates", s.h2),
            _p("Lines the projection found but did not report as cracks, and why; the elevation map draws them "
               "faint and dotted. An inspector who sees a crack among them can say so in the review.", s.small),
            _grid(table, [70 * mm, 25 * mm, 25 * mm, TEXT_W - 120 * mm], s)]


PROJECTION_MODES = {
    "surf": "incremental: SURF matches and USAC homographies with the covisible earlier images (the mesh's exact "
            "overlap where a homography did not hold); crack pixels already placed are linked, not cast again",
    "mesh": "incremental: the exact overlap with the covisible earlier images through the mesh; crack pixels "
            "already placed are linked, not cast again",
    "off": "every crack pixel of every image cast; repeats removed in 3-D"}


def _projection_rows(proj: dict[str, Any] | None) -> list[tuple[str, str]]:
    """The projection's method and its savings: which incremental mode ran, the rays it cast against casting all."""
    if not proj:
        return []
    rows = _rows(proj, [("mode", "Mode", lambda v: PROJECTION_MODES.get(str(v), str(v)))])
    if proj.get("rays_full"):
        cast, full = int(proj.get("rays_cast", 0)), int(proj["rays_full"])
        rows.append(("Rays cast", f"{cast:,} of {full:,} ({100 * cast / full:.0f} %)"))
    if proj.get("overlap_pairs"):
        rows.append(("Image pairs matched", f"{proj['overlap_pairs']} ({proj.get('homography_pairs', 0)} by "
                                            f"homography, {proj.get('mesh_pairs', 0)} through the mesh)"))
        rows.append(("Segments linked", f"{proj.get('linked_segments', 0)} of {proj.get('matched_segments', 0)} "
                                        "matched to earlier images' cracks"))
    return rows + _rows(proj, [("hits", "Hits", _text), ("duplicates_skipped", "Points seen again (dropped)", _text),
                               ("merged", "Pieces merged", _text), ("cracks", "Cracks", _text)])


def _method(content: ReportContent, s: _Styles) -> list[Flowable]:
    inputs = content.inputs
    plan = inputs.plan.derived.to_dict() if inputs.plan is not None else None
    sfm, mesh, seg, proj = inputs.sfm_stats, inputs.mesh_stats, inputs.segmentation_stats, inputs.projection_stats
    geo = (sfm or {}).get("georegistration")
    sections = [
        ("Flight plan", _rows(plan, [("standoff_m", "Standoff", _num(2, " m")), ("gsd_mm", "GSD", _num(3, " mm/px")),
                                     ("footprint_m", "Image footprint", lambda v: f"{v[0]:.2f} \u00d7 {v[1]:.2f} m"),
                                     ("overlap", "Overlap", lambda v: f"{100 * v['horizontal']:.0f} % horizontal, "
                                                                      f"{100 * v['vertical']:.0f} % vertical"),
                                     ("columns", "Columns \u00d7 rows", lambda v: f"{v} \u00d7 {plan['rows']}"),
                                     ("stops", "Stops", _text), ("images", "Images planned", _text),
                                     ("flight_time_s", "Flight time", lambda v: f"{float(v) / 60:.1f} min"),
                                     ("batteries", "Batteries", _text)])),
        ("Structure from motion", _rows(sfm, [("images_in", "Images in", _text), ("images_used", "Images used", _text),
                                              ("registered", "Registered", _text),
                                              ("unregistered", "Unregistered", _text), ("models", "Models", _text),
                                              ("mean_reprojection_error_px", "Mean reprojection error",
                                               _num(3, " px")),
                                              ("points", "Sparse points", _text),
                                              ("mean_track_length", "Mean track length", _num(2))])
         + _rows(geo, [("method", "Georegistration", _text), ("scale", "Scale", _num(5)),
                       ("residual_rms_m", "Georegistration residual (RMS)", lambda v: f"{float(v) * 1000:.1f} mm"),
                       ("inliers", "Inliers", _text), ("metric", "Metric", _text),
                       ("scale_uncertainty", "Scale uncertainty", _num(5))])),
        ("Mesh", _rows(mesh, [("method", "Method", _text), ("vertices", "Vertices", _text),
                              ("triangles", "Triangles", _text), ("fit", "Primitive fit", _text),
                              ("dense_points", "Dense points", _text),
                              ("coverage", "Coverage", lambda v: _text({k: x for k, x in v.items()
                                                                        if k not in ("counts", "extent")})
                               if isinstance(v, dict) else _text(v))])),
        ("Segmentation", _rows(seg, [("images", "Images segmented", _text), ("model", "Model", _text),
                                     ("thresholds", "Thresholds", _text), ("cracks_px", "Crack pixels", _text)])),
        ("Projection", _projection_rows(proj)),
    ]
    story: list[Flowable] = [PageBreak(), _p("Method and quality", s.h1),
                             _p("Figures as the processing stages recorded them (their stats.json files); the "
                                "report measures nothing itself.", s.small)]
    for title, rows in sections:
        story.append(_p(title, s.h2))
        story.append(_fields(rows, s, 55 * mm) if rows else _p("Not available (see Inputs not available).", s.small))
    story += _rejected_table((proj or {}).get("rejected_candidates") or [], s)
    story += [_p("Timings", s.h2), _p(_timings(sfm, mesh, seg, proj), s.small), _p("Known limitations", s.h2)]
    limits = ["Only the outer surface in the inspected region is assessed; shaded parts of the map were not seen "
              "sharply by two or more images and are not inspected.",
              "Widths are surface widths measured from the images at the GSD; depth is not measured. A width below "
              "the GSD is only known to be below it and is rated by that bound.",
              "The condition classes follow the job's width classes; the cause of cracking (shrinkage, load, "
              "corrosion) is not determined by this method."]
    if not inputs.metric:
        limits.insert(0, "The georegistration is NOT metric: the scale of lengths and widths is uncertain beyond "
                         "the stated uncertainties. Treat the measurements as relative.")
    story += [_p(f"\u2022 {line}", s.small) for line in limits]
    return story


def write_pdf(path: Path, content: ReportContent) -> Path:
    """Build ``report.pdf`` atomically (two passes, for the table of contents)."""
    font, bold = register_fonts()
    styles = _Styles(font, bold)
    job = content.inputs.job
    title = f"Crack condition report \u2013 {job.name if job else content.inputs.workspace.root.name}"
    story = (_cover(content, styles) + _summary(content, styles) + _figures(content, styles)
             + _crack_table(content, styles) + _review(content, styles) + _comparison(content, styles)
             + _details(content, styles) + _method(content, styles))
    with atomic_path(Path(path)) as tmp:
        _Document(tmp, title, styles, content.report_date).multiBuild(story)
    return Path(path)
