"""Evaluation results: threshold lists, AP arrays, the named metrics in percent, and their tables.

A protocol evaluates two *families* of metrics (shared/METRICS.md §3):

* ``absolute``: metric RTs; IoU, and pose thresholds in degrees and centimetres (IoU50, 5deg5cm, ...);
* ``scale_agnostic``: every RT replaced by ``[[R, t/s], [0, 0, 0, 1]]``; NIoU, and pose thresholds in
  degrees and percent of the object scale d (NIoU50, 5deg0.2d, ...).

Each family holds the raw AP arrays (fractions in [0, 1], one row per category, the mean over categories
separately) and reads the paper's named metrics off them, in percent.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..errors import InputError, describe
from ..types import F64

__all__ = [
    "FAMILIES",
    "Thresholds",
    "FamilyResult",
    "EvaluationReport",
    "TABLE_COLUMNS",
    "format_report",
    "dense_thresholds",
]

#: The two metric families, in the order of ``EvaluationReport.to_dict()``.
FAMILIES = ("scale_agnostic", "absolute")

#: The "no constraint" entries every protocol appends to the degree and shift lists.
UNCONSTRAINED_DEGREES = 360.0
UNCONSTRAINED_SHIFT = 100000.0

#: Columns of the paper's tables (issue 3): scale-agnostic, then absolute.
TABLE_COLUMNS: dict[str, tuple[str, ...]] = {
    "scale_agnostic": (
        "NIoU25", "NIoU50", "NIoU75", "5deg0.2d", "5deg0.5d", "10deg0.2d", "10deg0.5d", "0.2d", "0.5d", "5deg", "10deg",
    ),
    "absolute": ("IoU50", "IoU75", "5deg5cm", "5deg10cm", "10deg5cm", "10deg10cm"),
}  # fmt: skip

_TITLES = {"scale_agnostic": "scale-agnostic", "absolute": "absolute"}


def _float_tuple(name: str, values: Any, low: float, high: float | None) -> tuple[float, ...]:
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a sequence of numbers, got {describe(values)}") from None
    if a.ndim != 1:
        raise InputError(f"{name} must be a 1-D sequence of numbers, got shape {a.shape}")
    bad = ~np.isfinite(a) | (a < low) | (a > high if high is not None else False)
    if bad.any():
        interval = f"[{low}, {'inf' if high is None else high}]"
        raise InputError(f"{name} must hold finite numbers in {interval}, got {a[bad][0]}")
    return tuple(float(v) for v in a)


@dataclass(frozen=True)
class Thresholds:
    """The threshold lists of one metric family, as given to the evaluators.

    Attributes:
        iou: IoU thresholds tau; a prediction counts at tau if its IoU > tau (strict).
        degrees: rotation thresholds in degrees. The protocol appends 360 ("no constraint").
        shifts: translation thresholds: centimetres (absolute family) or percent of the object scale d
            (scale-agnostic family, so 20 means 0.2d). The protocol appends 1e5 ("no constraint").

    Example:
        >>> Thresholds(iou=(0.25, 0.5), degrees=(5, 10), shifts=(5,)).degrees
        (5.0, 10.0)
    """

    iou: tuple[float, ...]
    degrees: tuple[float, ...]
    shifts: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "iou", _float_tuple("iou", self.iou, 0.0, 1.0))
        object.__setattr__(self, "degrees", _float_tuple("degrees", self.degrees, 0.0, None))
        object.__setattr__(self, "shifts", _float_tuple("shifts", self.shifts, 0.0, None))

    def full_lists(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The lists the AP arrays are indexed by: iou, degrees + (360,), shifts + (1e5,)."""
        return self.iou, (*self.degrees, UNCONSTRAINED_DEGREES), (*self.shifts, UNCONSTRAINED_SHIFT)


def dense_thresholds(family: str) -> Thresholds:
    """Dense threshold sweeps for AP-vs-threshold curves.

    IoU 0 to 1 in steps of 0.01; rotation 0 to 70 degrees (absolute) or 0 to 60 degrees (scale-agnostic)
    in steps of 1; translation 0 to 25 cm in steps of 0.5 (absolute) or 0 to 50 % of d in steps of 1
    (scale-agnostic). These are the ranges of LaPose's ``eval_precise`` sweeps; they contain every named
    threshold, so a dense evaluation reports the same named metrics as the default one.

    Args:
        family: ``"absolute"`` or ``"scale_agnostic"``.

    Example:
        >>> t = dense_thresholds("absolute"); len(t.iou), t.degrees[-1], t.shifts[:3]
        (101, 70.0, (0.0, 0.5, 1.0))
    """
    iou = tuple(round(0.01 * k, 2) for k in range(101))
    if family == "absolute":
        return Thresholds(iou=iou, degrees=tuple(range(71)), shifts=tuple(0.5 * k for k in range(51)))
    if family == "scale_agnostic":
        return Thresholds(iou=iou, degrees=tuple(range(61)), shifts=tuple(range(51)))
    raise InputError(f"family must be one of {FAMILIES}, got {family!r}")


# --------------------------------------------------------------------------------------------- names
_IOU = re.compile(r"^(N?)IoU(\d+)$")
_DEG_CM = re.compile(r"^(\d+)deg(\d+)cm$")
_CM = re.compile(r"^(\d+)cm$")
_DEG = re.compile(r"^(\d+)deg$")
_DEG_D = re.compile(r"^(\d+)deg(0\.\d+)d$")
_D = re.compile(r"^(0\.\d+)d$")


def _index(values: Sequence[float], v: float) -> int | None:
    """First index of ``v`` in ``values`` (like ``list.index``), or None."""
    for i, x in enumerate(values):
        if math.isclose(x, v, rel_tol=0.0, abs_tol=1e-9):
            return i
    return None


class MetricIndex(NamedTuple):
    """Where a named metric sits: ``iou_ap[..., first]`` or ``pose_ap[..., first, second]``."""

    kind: str  # "iou" or "pose"
    first: int  # IoU index, or degree index
    second: int = 0  # shift index (pose only)


def metric_index(
    name: str, family: str, iou: Sequence[float], degrees: Sequence[float], shifts: Sequence[float]
) -> MetricIndex | None:
    """Where a named metric sits in a family's AP arrays, or None if its threshold is not in the lists.

    ``IoU<k>`` / ``NIoU<k>`` read ``iou_ap[tau = k/100]``; ``<a>deg<b>cm`` / ``<a>deg<x>d`` read
    ``pose_ap[a, b cm or 100*x %]``; ``<b>cm`` / ``<x>d`` use the last (unconstrained) degree entry and
    ``<a>deg`` the last (unconstrained) shift entry; degree and shift entries are found with the first
    match, like the evaluators' ``list.index``.

    Example:
        >>> metric_index("5deg0.2d", "scale_agnostic", [0.1], [5, 10, 360], [5, 10, 20, 1e5])
        MetricIndex(kind='pose', first=0, second=2)
    """
    absolute = family == "absolute"
    m = _IOU.match(name)
    if m:
        if (m.group(1) == "N") == absolute:
            return None
        i = _index(iou, int(m.group(2)) / 100)
        return None if i is None else MetricIndex("iou", i)
    last_deg, last_shift = len(degrees) - 1, len(shifts) - 1
    deg_shift: tuple[float | None, float | None] | None = None
    if absolute and (m := _DEG_CM.match(name)):
        deg_shift = (float(m.group(1)), float(m.group(2)))
    elif absolute and (m := _CM.match(name)):
        deg_shift = (None, float(m.group(1)))
    elif not absolute and (m := _DEG_D.match(name)):
        deg_shift = (float(m.group(1)), 100 * float(m.group(2)))
    elif not absolute and (m := _D.match(name)):
        deg_shift = (None, 100 * float(m.group(1)))
    elif m := _DEG.match(name):
        deg_shift = (float(m.group(1)), None)
    if deg_shift is None:
        return None
    d = last_deg if deg_shift[0] is None else _index(degrees, deg_shift[0])
    s = last_shift if deg_shift[1] is None else _index(shifts, deg_shift[1])
    if d is None or s is None:
        return None
    return MetricIndex("pose", d, s)


# --------------------------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class FamilyResult:
    """The APs of one metric family.

    Attributes:
        family: ``"absolute"`` or ``"scale_agnostic"``.
        categories: the category names, in the row order of the arrays.
        metric_names: the protocol's named metrics available with these thresholds, in report order.
        iou_thresholds: (n_iou,) the IoU thresholds.
        degree_thresholds: (n_deg,) degrees, ending with the appended 360.
        shift_thresholds: (n_shift,) cm or percent of d, ending with the appended 1e5.
        iou_ap: (C, n_iou) float64 AP per category and IoU threshold, fractions in [0, 1], NaN where a
            category has predictions but no gt.
        pose_ap: (C, n_deg, n_shift) float64 AP per category and (degree, shift) threshold pair.
        iou_ap_mean: (n_iou,) mean over the C categories (NaN if any category is NaN).
        pose_ap_mean: (n_deg, n_shift) mean over the C categories.
        num_gt: (C,) int64 ground-truth objects per category.
        num_pred: (C,) int64 predictions per category.
    """

    family: str
    categories: tuple[str, ...]
    metric_names: tuple[str, ...]
    iou_thresholds: tuple[float, ...]
    degree_thresholds: tuple[float, ...]
    shift_thresholds: tuple[float, ...]
    iou_ap: F64
    pose_ap: F64
    iou_ap_mean: F64
    pose_ap_mean: F64
    num_gt: np.ndarray
    num_pred: np.ndarray

    def ap(self, name: str, category: str | None = None) -> float:
        """A named metric as a fraction in [0, 1]: the mean over categories, or one category's AP.

        Raises:
            InputError: if the name is not one of ``metric_names`` or the category is unknown.
        """
        if name not in self.metric_names:
            raise InputError(f"name must be one of {list(self.metric_names)}, got {name!r}")
        where = metric_index(name, self.family, self.iou_thresholds, self.degree_thresholds, self.shift_thresholds)
        assert where is not None  # metric_names holds resolvable names only
        if category is None:
            iou, pose = self.iou_ap_mean, self.pose_ap_mean
        else:
            if category not in self.categories:
                raise InputError(f"category must be one of {list(self.categories)}, got {category!r}")
            row = self.categories.index(category)
            iou, pose = self.iou_ap[row], self.pose_ap[row]
        return float(iou[where.first] if where.kind == "iou" else pose[where.first, where.second])

    @property
    def mean_percent(self) -> dict[str, float]:
        """``{metric name: mean AP in percent}`` (NaN stays NaN)."""
        return {name: 100 * self.ap(name) for name in self.metric_names}

    @property
    def per_class_percent(self) -> dict[str, dict[str, float]]:
        """``{category: {metric name: AP in percent}}``."""
        return {c: {name: 100 * self.ap(name, c) for name in self.metric_names} for c in self.categories}


def family_result(
    family: str,
    categories: Sequence[str],
    names: Sequence[str],
    thresholds: Thresholds,
    iou_ap: F64,
    pose_ap: F64,
    num_gt: np.ndarray,
    num_pred: np.ndarray,
) -> FamilyResult:
    """Assemble a :class:`FamilyResult`: class means, and the names resolvable with these thresholds."""
    iou, deg, shift = thresholds.full_lists()
    available = tuple(n for n in names if metric_index(n, family, iou, deg, shift) is not None)
    return FamilyResult(
        family=family,
        categories=tuple(categories),
        metric_names=available,
        iou_thresholds=iou,
        degree_thresholds=deg,
        shift_thresholds=shift,
        iou_ap=iou_ap,
        pose_ap=pose_ap,
        iou_ap_mean=np.mean(iou_ap, axis=0),
        pose_ap_mean=np.mean(pose_ap, axis=0),
        num_gt=num_gt,
        num_pred=num_pred,
    )


@dataclass(frozen=True, eq=False)
class EvaluationReport:
    """The result of :func:`lightproto.metrics.evaluate`: both metric families of one protocol.

    Attributes:
        protocol: ``"unidp"`` or ``"lapose"``.
        categories: category names (0-based API order; the records' class ids are these + 1).
        num_images: number of evaluated records.
        scale_agnostic: NIoU, 5deg0.2d, ... (:class:`FamilyResult`).
        absolute: IoU50, 5deg5cm, ... (:class:`FamilyResult`).
    """

    protocol: str
    categories: tuple[str, ...]
    num_images: int
    scale_agnostic: FamilyResult
    absolute: FamilyResult

    def family(self, name: str) -> FamilyResult:
        """The family called ``name`` (``"absolute"`` or ``"scale_agnostic"``)."""
        if name not in FAMILIES:
            raise InputError(f"name must be one of {FAMILIES}, got {name!r}")
        return self.scale_agnostic if name == "scale_agnostic" else self.absolute

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """``{"scale_agnostic": {"mean": {name: %}, "per_class": {category: {name: %}}}, "absolute": ...}``.

        Values are Python floats in percent; NaN stays NaN (``json.dumps`` writes it as ``NaN``).
        """
        return {
            f: {"mean": self.family(f).mean_percent, "per_class": self.family(f).per_class_percent} for f in FAMILIES
        }


# --------------------------------------------------------------------------------------------- tables
def _cell(v: float) -> str:
    return "nan" if math.isnan(v) else f"{v:.1f}"


def _rows(fam: FamilyResult, per_class: bool) -> tuple[list[str], list[list[str]]]:
    cols = [c for c in TABLE_COLUMNS[fam.family] if c in fam.metric_names]
    if not per_class:
        return cols, [["mean", *(_cell(100 * fam.ap(c)) for c in cols)]]
    return cols, [[cat, *(_cell(100 * fam.ap(c, cat)) for c in cols)] for cat in fam.categories]


def _text_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        return "  ".join([first, *(v.rjust(w) for v, w in zip(cells[1:], widths[1:], strict=True))])

    return "\n".join(line(r) for r in [header, *rows])


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def format_report(report: EvaluationReport, fmt: str = "table") -> str:
    """The paper's tables as text: the scale-agnostic means, the absolute means, then both per class.

    Args:
        report: an :class:`EvaluationReport`.
        fmt: ``"table"`` (aligned plain text) or ``"markdown"``. AP in percent, one decimal.

    Returns:
        The tables, ending with a newline.

    Raises:
        InputError: on another ``fmt``.
    """
    if fmt not in ("table", "markdown"):
        raise InputError(f"fmt must be 'table' or 'markdown', got {fmt!r}")
    fams = (report.scale_agnostic, report.absolute)
    sections = []
    for per_class in (False, True):
        for fam in fams:
            cols, rows = _rows(fam, per_class)
            what = "per category" if per_class else f"mean over {len(fam.categories)} categories"
            title = f"{_TITLES[fam.family]}, {what} (AP %)"
            first = "category" if per_class else ""
            if fmt == "table":
                sections.append(f"{title}\n{_text_table([first, *cols], rows)}")
            else:
                sections.append(f"### {title}\n\n{_markdown_table([first or ' ', *cols], rows)}")
    n_gt = int(report.absolute.num_gt.sum())
    n_pred = int(report.absolute.num_pred.sum())
    head = f"protocol {report.protocol}: {report.num_images} images, {n_gt} gt objects, {n_pred} predictions"
    if fmt == "markdown":
        head = f"**{head}**"
    return "\n\n".join([head, *sections]) + "\n"
