"""AP-versus-threshold curves per category, as the NOCS-lineage tools draw them (matplotlib, optional).

One PNG per metric family with three panels: AP against the IoU (NIoU) threshold, against the rotation
threshold (translation unconstrained) and against the translation threshold (rotation unconstrained),
one line per category plus the mean. Evaluate with :func:`lightproto.metrics.dense_thresholds` first for
smooth curves; the default lists give a handful of points.

matplotlib is imported only when a plot is drawn; without it, :func:`plot_curves` raises a
:class:`~lightproto.errors.LightprotoError` that says how to install it. Figures are built with
``matplotlib.figure.Figure`` (no pyplot, no global state) and written atomically.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_save
from ..errors import InputError, LightprotoError, describe
from .report import FAMILIES, EvaluationReport, FamilyResult

__all__ = ["plot_curves", "curve_data", "require_matplotlib"]

#: Degree and shift entries at or above these are "unconstrained" (360, 1e4 cm, 1e5) and not plotted.
_MAX_PLOTTED_DEGREES = 360.0
_MAX_PLOTTED_SHIFT = 1e4

_AXIS_LABELS = {
    "absolute": ("3D IoU threshold", "rotation threshold (degrees)", "translation threshold (cm)"),
    "scale_agnostic": ("NIoU threshold", "rotation threshold (degrees)", "translation threshold (d)"),
}


def require_matplotlib() -> Any:
    """Import matplotlib's ``Figure`` class, or raise a LightprotoError saying how to install matplotlib."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise LightprotoError(
            "plots need matplotlib, which is not installed: pip install 'lightproto[plots]' (or pip install matplotlib)"
        ) from None
    return Figure


def curve_data(fam: FamilyResult) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The three curves of one family: ``{"iou" | "rotation" | "translation": (x, AP)}``.

    ``AP`` has one row per category and a last row for the mean. The rotation curve reads the last
    (unconstrained) shift column, the translation curve the last (unconstrained) degree row; entries that
    are themselves unconstrained (>= 360 degrees, >= 1e4 shift) are dropped. Scale-agnostic translation
    thresholds are returned in units of d (percent / 100).

    Example:
        >>> import lightproto.metrics as m
        >>> rec = {"gt_class_ids": [], "gt_RTs": [], "gt_scales": [], "pred_class_ids": [], "pred_RTs": [],
        ...        "pred_scales": []}
        >>> x, ap = curve_data(m.evaluate([rec]).scale_agnostic)["translation"]
        >>> x.tolist(), ap.shape
        ([0.05, 0.1, 0.2, 0.5], (7, 4))
    """
    deg = np.array(fam.degree_thresholds)
    sh = np.array(fam.shift_thresholds)
    d_keep = np.flatnonzero(deg < _MAX_PLOTTED_DEGREES)
    s_keep = np.flatnonzero(sh < _MAX_PLOTTED_SHIFT)
    iou = np.vstack([fam.iou_ap, fam.iou_ap_mean[None]])
    pose = np.concatenate([fam.pose_ap, fam.pose_ap_mean[None]])
    x_shift = sh[s_keep] / 100 if fam.family == "scale_agnostic" else sh[s_keep]
    return {
        "iou": (np.array(fam.iou_thresholds), iou),
        "rotation": (deg[d_keep], pose[:, d_keep, -1]),
        "translation": (x_shift, pose[:, -1, s_keep]),
    }


def plot_curves(report: EvaluationReport, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Write the AP-vs-threshold curves of both families as PNGs into ``out_dir``.

    Args:
        report: an :class:`~lightproto.metrics.EvaluationReport` (dense thresholds give smooth curves).
        out_dir: folder to write to (created if missing).

    Returns:
        The written files: ``<out_dir>/<protocol>_<family>_ap_curves.png`` for both families.

    Raises:
        InputError: if ``report`` is not an EvaluationReport.
        LightprotoError: if matplotlib is not installed.
    """
    if not isinstance(report, EvaluationReport):
        raise InputError(f"report must be an EvaluationReport, got {describe(report)}")
    Figure = require_matplotlib()
    out = Path(out_dir)
    written = []
    for family in FAMILIES:
        fam = report.family(family)
        data = curve_data(fam)
        fig = Figure(figsize=(18, 5.5), layout="constrained")
        axes = fig.subplots(1, 3)
        for ax, key, xlabel in zip(axes, ("iou", "rotation", "translation"), _AXIS_LABELS[family], strict=True):
            x, ap = data[key]
            for row, name in enumerate((*fam.categories, "mean")):
                style = {"color": "black", "linewidth": 2.5} if name == "mean" else {"linewidth": 1.5}
                ax.plot(x, 100 * ap[row], marker="." if len(x) < 20 else None, label=name, **style)
            ax.set_xlabel(xlabel)
            ax.set_ylabel("AP (%)")
            ax.set_ylim(-2, 102)
            ax.grid(alpha=0.3)
        axes[-1].legend(loc="lower right")
        fig.suptitle(f"{report.protocol} protocol, {family.replace('_', '-')} metrics, {report.num_images} images")
        path = out / f"{report.protocol}_{family}_ap_curves.png"
        atomic_save(path, functools.partial(fig.savefig, dpi=100))
        written.append(path)
    return written
