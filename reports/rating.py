"""Condition rating from crack width classes, and how widths and lengths are printed.

The job's ``report.width_classes_mm`` are the class boundaries (default 0.2, 0.3, 1.0 mm:
classes < 0.2, 0.2-0.3, 0.3-1.0 and >= 1.0 mm). A crack's class is that of its maximum
width as measured by projection; a crack flagged ``below_resolution`` has no trustworthy
width, only an upper bound (the GSD), so it is rated by that bound — conservative — and
printed as "< bound", never as a number. The structure's rating is its worst crack's class.
A job whose model is not metric (its scale not fixed: real photographs without GPS or
control, one flat face) gets no class at all (:func:`unrated_classes`): its widths are in
model units, and a class in millimetres would be a number nobody measured.

The recommendations are the usual guidance for reinforced-concrete towers and piers (the
0.2-0.3 mm band is where EN 1992-1-1 sets its crack-width limits for the exposure classes
of outdoor concrete); the owner's maintenance manual and a structural engineer decide.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

DEFAULT_CLASSES_MM = (0.2, 0.3, 1.0)
"""Class boundaries when the job gives none (mm)."""

# Severity ladder for any number of classes: class k of n takes the entry at k * 3 / (n - 1).
_LADDER = (
    ("minor", "Hairline cracking. Record; re-inspect at the next regular inspection."),
    ("moderate", "Fine cracking at the usual serviceability limit. Monitor; re-inspect within 12 months and "
                 "compare widths."),
    ("significant", "Cracking beyond the serviceability limit. Have the cause assessed; consider sealing or "
                    "injection; re-inspect within 6 months."),
    ("severe", "Wide cracking. Structural engineer's assessment without delay; repair; restrict operation "
               "if the assessment requires it."),
)

_CLASS_COLOURS = ("#2e9d4e", "#e0b000", "#f07c12", "#d62728")


@dataclass(frozen=True)
class WidthClass:
    """One class of the rating: its number (1 = least severe), bounds in mm, name and advice."""

    number: int
    lower_mm: float | None
    upper_mm: float | None
    name: str
    recommendation: str
    colour: str

    @property
    def label(self) -> str:
        """The width range as printed, e.g. ``0.2 - 0.3 mm``, ``< 0.2 mm``, ``>= 1.0 mm``."""
        if self.lower_mm is None and self.upper_mm is None:
            return "any width (not metric)"
        if self.lower_mm is None:
            return f"< {self.upper_mm:g} mm"
        if self.upper_mm is None:
            return f"\u2265 {self.lower_mm:g} mm"
        return f"{self.lower_mm:g} \u2013 {self.upper_mm:g} mm"


def _colour(index: int, count: int) -> str:
    if count == len(_CLASS_COLOURS):
        return _CLASS_COLOURS[index]
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    # Other class counts: sample a green-to-red ramp so the order stays readable.
    return to_hex(colormaps["RdYlGn_r"](0.1 + 0.85 * index / max(count - 1, 1)))


def width_classes(bounds_mm: list[float] | tuple[float, ...] = DEFAULT_CLASSES_MM) -> list[WidthClass]:
    """The ``len(bounds) + 1`` classes delimited by increasing ``bounds_mm``."""
    count = len(bounds_mm) + 1
    classes = []
    for index in range(count):
        rung = _LADDER[round(index * (len(_LADDER) - 1) / max(count - 1, 1))]
        classes.append(WidthClass(
            number=index + 1,
            lower_mm=None if index == 0 else float(bounds_mm[index - 1]),
            upper_mm=None if index == count - 1 else float(bounds_mm[index]),
            name=rung[0], recommendation=rung[1], colour=_colour(index, count)))
    return classes


UNRATED_NAME = "not rated"


def unrated_classes() -> list[WidthClass]:
    """The single "class" of a job whose model is not metric: every crack, no width bound, grey."""
    return [WidthClass(number=0, lower_mm=None, upper_mm=None, name=UNRATED_NAME,
                       recommendation="The model's scale is not fixed, so widths are not millimetres: fly with RTK "
                                      "or set ground control points and report again.", colour="#8c8c8c")]


def resolution_limit_mm(crack: dict[str, Any], gsd_mm: float | None) -> float:
    """Upper bound of a below-resolution crack's width: its ``width_upper_bound_mm`` (what the width method
    resolves at the job's GSD), else the GSD (files written before the bound), else its reported maximum."""
    if crack.get("width_upper_bound_mm") is not None:
        return float(crack["width_upper_bound_mm"])
    return float(gsd_mm) if gsd_mm else float(crack["max_width_mm"])


def rated_width_mm(crack: dict[str, Any], gsd_mm: float | None) -> float:
    """The width a crack is rated by: its maximum, or its resolution bound when below resolution."""
    if crack.get("below_resolution"):
        return max(resolution_limit_mm(crack, gsd_mm), float(crack["max_width_mm"]))
    return float(crack["max_width_mm"])


def resolution_statement(classes: list[WidthClass], floor_mm: float, gsd_mm: float | None = None,
                         standoff_m: float | None = None) -> str:
    """Which of the job's class boundaries this flight's widths tell apart, and the re-flight that would
    resolve the finest one (issue 19). The GSD is proportional to the standoff for a given camera (the
    planner's formula, ``geometry.imaging.gsd_mm``), so the standoff that resolves a width follows from the
    flight's measured GSD and its standoff where the plan is known; else the GSD it needs is given."""
    bounds = [c.lower_mm for c in classes[1:] if c.lower_mm is not None]
    if not bounds:
        return "No width classes."
    below = [b for b in bounds if b < floor_mm]
    text = f"Widths are resolved from {fmt_mm(floor_mm)} mm at this flight's GSD."
    if not below:
        return text + f" Every class boundary ({', '.join(f'{b:g}' for b in bounds)} mm) lies above it: the " \
                      "classes are told apart."
    told = [b for b in bounds if b >= floor_mm]
    text += (f" The class boundar{'y' if len(below) == 1 else 'ies'} at {', '.join(f'{b:g}' for b in below)} mm "
             f"lie{'s' if len(below) == 1 else ''} below it: a crack under {fmt_mm(floor_mm)} mm is reported as "
             f"< {fmt_mm(floor_mm)} mm and rated by that bound, so the classes "
             f"{', '.join(str(c.number) for c in classes if c.upper_mm is not None and c.upper_mm <= floor_mm)} "
             f"and {classify(floor_mm - 1e-9, classes).number} are not told apart")
    text += f" (told apart: {', '.join(f'{b:g}' for b in told)} mm)." if told else "."
    if not gsd_mm:
        return text
    finest = min(below)
    gsd_needed = gsd_mm * finest / floor_mm  # the floor is a fixed number of pixels
    if standoff_m:
        text += (f" To resolve {finest:g} mm, fly at a standoff of {standoff_m * gsd_needed / gsd_mm:.2f} m or "
                 f"less with this camera (now {standoff_m:.2f} m), or with a lens {gsd_mm / gsd_needed:.1f} times "
                 f"as long.")
    else:
        text += f" To resolve {finest:g} mm, fly at a GSD of {fmt_mm(gsd_needed, 3)} mm or finer."
    return text


def classify(width_mm: float, classes: list[WidthClass]) -> WidthClass:
    """The class a width falls in (a width on a boundary belongs to the class above it)."""
    bounds = [c.lower_mm for c in classes[1:]]
    return classes[bisect.bisect_right(bounds, width_mm)]


def crack_class(crack: dict[str, Any], classes: list[WidthClass], gsd_mm: float | None) -> WidthClass:
    """The class of one crack (``crack`` is a cracks.json entry): the inspector's where the review gives one
    (``review_class``, set by ``ReportInputs.cracks``), else that of its rated width."""
    reviewed = next((c for c in classes if c.number == crack.get("review_class")), None)
    # A job that is not metric has no numbered classes to take the inspector's from: it stays unrated.
    return reviewed if reviewed is not None else classify(rated_width_mm(crack, gsd_mm), classes)


def uniform_width_mm(crack: dict[str, Any], classes: list[WidthClass], gsd_mm: float | None) -> float | None:
    """The one width to colour a crack by along its whole length where its class is not read off the widths
    along it (below resolution, or the inspector's class): its class's lower bound; else None."""
    if crack.get("below_resolution") or crack.get("review_class") is not None:
        return crack_class(crack, classes, gsd_mm).lower_mm or 0.0
    return None


def severity_key(crack: dict[str, Any], classes: list[WidthClass], gsd_mm: float | None) -> tuple:
    """Sort key, most severe first: class, then rated width, then length, then id."""
    return (-crack_class(crack, classes, gsd_mm).number, -rated_width_mm(crack, gsd_mm),
            -float(crack["length_mm"]), str(crack["id"]))


def fmt_mm(value: float | None, decimals: int = 2) -> str:
    """A millimetre figure, or an en dash when there is none."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "\u2013"
    return f"{float(value):.{decimals}f}"


def fmt_length(length_mm: float) -> str:
    """Crack length as printed: whole millimetres."""
    return f"{float(length_mm):.0f} mm"


def fmt_width(crack: dict[str, Any], key: str, gsd_mm: float | None, with_uncertainty: bool = True) -> str:
    """A width field of a crack as printed: ``0.35 ± 0.04 mm``, or ``< 0.10 mm (below resolution)``."""
    if crack.get("below_resolution"):
        return f"< {fmt_mm(resolution_limit_mm(crack, gsd_mm))} mm (below resolution)"
    text = f"{fmt_mm(crack.get(key))}"
    uncertainty = crack.get("width_uncertainty_mm")
    if with_uncertainty and uncertainty is not None:
        text += f" \u00b1 {fmt_mm(uncertainty)}"
    return text + " mm"
