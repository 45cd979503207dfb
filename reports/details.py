"""The per-crack detail block's pictures: image crops with the detection overlaid, width along the length.

Crops come from the source images the crack was seen in (``images`` of its cracks.json
entry), with the segmentation's mask tinted and its skeleton drawn. Which segments of an
image belong to the crack is given by an optional ``segments: [{image, segment}]`` list on
the crack (projection knows it); without one every segment of that image is drawn and the
crop frames them all. The width plot is vector (reportlab graphics), one per crack, cheap
enough for hundreds of cracks; its abscissa is the polyline's arc length scaled to the
reported ``length_mm``, so the plot ends at the length the table prints.
"""

from __future__ import annotations

import io
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw
from reportlab.graphics.shapes import Drawing, Line, PolyLine, Rect, String
from reportlab.lib import colors

from core.images import open_image
from geometry.polylines import arc_length
from reports.inputs import ReportInputs
from reports.rating import WidthClass

CROP_PX = 480
"""Longest side of a crop as embedded (pixels): sharp at the block's printed size."""
MARGIN_FRACTION = 0.35
"""Context around the crack's pixels, as a fraction of their extent (at least 48 px)."""


@lru_cache(maxsize=8)
def _open_rgb(path: Path) -> Image.Image:
    # Cracks are listed by severity, not by image, so a few decoded images are kept at hand.
    with open_image(path) as image:
        return image.convert("RGB")


def _segments_for(crack: dict[str, Any], image: str, features: dict[str, Any]) -> list[dict[str, Any]]:
    links = crack.get("segments")
    segments = features.get("segments", [])
    if not links:
        return segments
    wanted = {str(link["segment"]) for link in links if Path(str(link["image"])).stem == Path(image).stem}
    return [s for s in segments if str(s["id"]) in wanted]


def crop(inputs: ReportInputs, crack: dict[str, Any], image: str) -> tuple[bytes, str] | None:
    """A JPEG crop of ``image`` around ``crack`` with the detection overlaid, and its caption; None without
    the image."""
    path = inputs.image_path(image)
    if path is None:
        return None
    picture = _open_rgb(path)
    features = inputs.features(image)
    skeletons = [np.asarray(s["skeleton_px"], dtype=float).reshape(-1, 2)
                 for s in (_segments_for(crack, image, features) if features else [])]
    skeletons = [s for s in skeletons if len(s)]
    width, height = picture.size
    if skeletons:
        everything = np.vstack(skeletons)
        lo, hi = everything.min(axis=0), everything.max(axis=0)
        pad = np.maximum((hi - lo) * MARGIN_FRACTION, 48.0)
        box = (int(max(0, lo[0] - pad[0])), int(max(0, lo[1] - pad[1])),
               int(min(width, hi[0] + pad[0]) + 0.999), int(min(height, hi[1] + pad[1]) + 0.999))
        caption = f"{Path(image).name}: detection overlaid"
    else:
        box = (0, 0, width, height)
        caption = f"{Path(image).name}: whole image (no segmentation features)"
    region = picture.crop(box)
    mask_path = inputs.mask_path(image)
    if mask_path is not None:
        with open_image(mask_path) as mask:
            alpha = mask.convert("L").crop(box).point(lambda v: 110 if v >= 128 else 0)
        region = Image.composite(Image.new("RGB", region.size, (230, 30, 30)), region, alpha)
    scale = CROP_PX / max(region.size)
    size = (max(1, round(region.size[0] * scale)), max(1, round(region.size[1] * scale)))
    region = region.resize(size, Image.Resampling.LANCZOS)
    draw = ImageDraw.Draw(region)
    for skeleton in skeletons:
        # COLMAP coordinates are continuous (top-left pixel centre at (0.5, 0.5)); PIL draws on pixel
        # centres at integers, hence the half-pixel shift after scaling.
        xy = (skeleton - np.array(box[:2])) * scale - 0.5
        draw.line([tuple(p) for p in xy], fill=(255, 230, 0), width=max(1, round(size[0] / 240)))
    buffer = io.BytesIO()
    region.save(buffer, format="JPEG", quality=85)
    return buffer.getvalue(), caption


def crack_crops(inputs: ReportInputs, crack: dict[str, Any], limit: int) -> list[tuple[bytes, str]]:
    """Up to ``limit`` crops of the crack, from the images it was seen in, in their listed order."""
    crops = []
    for image in crack.get("images", []):
        if len(crops) >= limit:
            break
        result = crop(inputs, crack, image)
        if result is not None:
            crops.append(result)
    return crops


def _nice_step(span: float) -> float:
    raw = span / 4.0
    magnitude = 10 ** np.floor(np.log10(max(raw, 1e-12)))
    return float(min((m * magnitude for m in (1, 2, 2.5, 5, 10) if m * magnitude >= raw), default=raw))


def position_along_mm(crack: dict[str, Any]) -> np.ndarray:
    """Position (mm) of each polyline point along the crack's main path, scaled so that it ends at the reported
    ``length_mm`` (which counts the branches too): the abscissa of the width plot."""
    arc = arc_length(crack["polyline_m"])
    return arc / arc[-1] * float(crack["length_mm"]) if arc[-1] > 0 else arc


def width_plot(crack: dict[str, Any], classes: list[WidthClass], font: str, gsd_mm: float | None,
               size: tuple[float, float] = (250.0, 120.0)) -> Drawing:
    """Width (mm) against position along the crack (mm) as a vector drawing, class bounds dashed."""
    w_total, h_total = size
    left, bottom, right, top = 34.0, 22.0, 8.0, 13.0
    pw, ph = w_total - left - right, h_total - bottom - top
    along = position_along_mm(crack)
    widths = np.asarray(crack["widths_mm"], dtype=float)
    x_max = max(float(along[-1]), 1e-6)
    bounds = [c.lower_mm for c in classes[1:]]
    y_max = max(float(widths.max(initial=0.0)) * 1.15, min(bounds, default=0.0) * 1.1, 1e-3)
    # The renderer's initial state; without it the drawing selects (and the PDF lists) Helvetica.
    drawing = Drawing(w_total, h_total, initialFontName=font)
    drawing.add(Rect(left, bottom, pw, ph, strokeColor=colors.grey, fillColor=None, strokeWidth=0.5))

    def x_of(v: float) -> float:
        return left + pw * v / x_max

    def y_of(v: float) -> float:
        return bottom + ph * v / y_max

    for bound, cls in zip(bounds, classes[1:], strict=True):
        if bound <= y_max:
            drawing.add(Line(left, y_of(bound), left + pw, y_of(bound), strokeColor=colors.HexColor(cls.colour),
                             strokeWidth=0.6, strokeDashArray=[3, 2]))
    if gsd_mm and gsd_mm <= y_max:
        drawing.add(Line(left, y_of(gsd_mm), left + pw, y_of(gsd_mm), strokeColor=colors.grey, strokeWidth=0.5,
                         strokeDashArray=[1, 2]))
        drawing.add(String(left + pw - 2, y_of(gsd_mm) + 2, "GSD", fontName=font, fontSize=5, textAnchor="end",
                           fillColor=colors.grey))
    xy = [c for v, w in zip(along, widths, strict=True) for c in (x_of(float(v)), y_of(float(w)))]
    drawing.add(PolyLine(xy, strokeColor=colors.HexColor("#1f4e79"), strokeWidth=1.0))
    for axis, limit, fmt in (("x", x_max, "{:.0f}"), ("y", y_max, "{:.2f}")):
        step = _nice_step(limit)
        for value in np.arange(0.0, limit + 1e-9, step):
            if axis == "x":
                drawing.add(String(x_of(value), bottom - 8, fmt.format(value), fontName=font, fontSize=5.5,
                                   textAnchor="middle"))
            else:
                drawing.add(String(left - 3, y_of(value) - 2, fmt.format(value), fontName=font, fontSize=5.5,
                                   textAnchor="end"))
    drawing.add(String(left + pw / 2, 3, "along the crack (mm)", fontName=font, fontSize=6, textAnchor="middle"))
    drawing.add(String(4, bottom + ph + 5, "width (mm)", fontName=font, fontSize=6))
    return drawing
