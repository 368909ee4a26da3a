"""Evaluation of category-level 9D pose results: the UniDP and LaPose protocols of the NOCS lineage.

``evaluate(records, protocol="unidp")`` takes one record per image in the NOCS result-pickle layout and
returns an :class:`EvaluationReport` with the scale-agnostic (NIoU, 5deg0.2d, ...) and absolute (IoU,
5deg5cm, ...) metric families, in percent per category and mean, plus the raw AP arrays. The two
protocols are specified in shared/METRICS.md and shared/METRICS_LAPOSE.md and reproduce their
official evaluators to 1e-6 on the reference cases, quirks included.

numpy and scipy only; plotting (:mod:`lightproto.metrics.plots`) imports matplotlib lazily.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import Any

from ..errors import InputError, describe
from ..types import CATEGORIES
from ..validation import check_choice
from . import lapose as _lapose
from . import unidp as _unidp
from ._records import flatten_records
from .lapose import METRIC_NAMES as LAPOSE_METRIC_NAMES
from .lapose import evaluate_lapose
from .primitives import (
    average_precision,
    box_iou,
    normalize_rt,
    rotation_error_deg,
    rt_scale,
    shift_error,
)
from .report import FAMILIES, EvaluationReport, FamilyResult, Thresholds, dense_thresholds, format_report
from .unidp import DEFAULT_SYM_CLASSES, evaluate_unidp
from .unidp import METRIC_NAMES as UNIDP_METRIC_NAMES

__all__ = [
    "PROTOCOLS",
    "evaluate",
    "default_thresholds",
    "EvaluationReport",
    "FamilyResult",
    "Thresholds",
    "dense_thresholds",
    "format_report",
    "metric_names",
    "rt_scale",
    "normalize_rt",
    "box_iou",
    "rotation_error_deg",
    "shift_error",
    "average_precision",
]

#: The evaluation protocols.
PROTOCOLS = ("unidp", "lapose")


def _check_protocol(protocol: Any) -> str:
    check_choice("protocol", protocol, PROTOCOLS)
    return str(protocol)


def default_thresholds(protocol: str, family: str) -> Thresholds:
    """The threshold lists a protocol's official script uses for one family.

    Example:
        >>> default_thresholds("lapose", "scale_agnostic").shifts
        (5.0, 10.0, 20.0, 50.0)
    """
    mod = _unidp if _check_protocol(protocol) == "unidp" else _lapose
    if family not in FAMILIES:
        raise InputError(f"family must be one of {FAMILIES}, got {family!r}")
    return mod.DEFAULT_THRESHOLDS[family]


def metric_names(protocol: str, family: str) -> tuple[str, ...]:
    """The named metrics a protocol reports for one family, in report order.

    Example:
        >>> metric_names("lapose", "absolute")[:4]
        ('IoU10', 'IoU25', 'IoU50', 'IoU75')
    """
    names = UNIDP_METRIC_NAMES if _check_protocol(protocol) == "unidp" else LAPOSE_METRIC_NAMES
    if family not in FAMILIES:
        raise InputError(f"family must be one of {FAMILIES}, got {family!r}")
    return names[family]


def _check_thresholds(name: str, value: Any, protocol: str, family: str) -> Thresholds:
    if value is None:
        return default_thresholds(protocol, family)
    if not isinstance(value, Thresholds):
        raise InputError(f"{name} must be a Thresholds or None, got {describe(value)}")
    return value


def evaluate(
    records: Sequence[Any],
    protocol: str = "unidp",
    *,
    categories: Sequence[str] = CATEGORIES,
    sym_classes: Collection[str] | None = None,
    absolute: Thresholds | None = None,
    scale_agnostic: Thresholds | None = None,
) -> EvaluationReport:
    """Evaluate per-image results with the UniDP or the LaPose protocol.

    Each record is one image in the NOCS result-pickle layout (a dict; other keys are ignored):

    * ``gt_class_ids`` (N,): 1-based category ids (``categories[id - 1]``);
    * ``gt_RTs`` (N, 4, 4): ``[[s*R, t], [0, 0, 0, 1]]``, object -> camera, t in metres;
    * ``gt_scales`` (N, 3): canonical box extents ("sizes"; the metric box is ``s * size``);
    * ``gt_handle_visibility`` (N,): 0/1, read for ``mug`` only; optional (default all 1);
    * ``pred_class_ids`` (M,): 1-based, integer values;
    * ``pred_RTs`` (M, 4, 4) and ``pred_scales`` (M, 3): as for the gt;
    * ``pred_scores`` (M,): required by ``"lapose"``, never read by ``"unidp"``.

    Both protocols compute the same two families (shared/METRICS.md §3): ``absolute`` on the RTs as given
    (IoU, and pose thresholds in degrees and cm) and ``scale_agnostic`` on ``[[R, t/s], [0, 0, 0, 1]]``
    with each object divided by its own scale ``s = cbrt(det(RT[:3, :3]))`` (NIoU, and degrees and percent
    of d, so "0.2d" is a translation error below 0.2 * s). Sizes are never renormalised.

    ``protocol="unidp"`` is the official evaluator of the UniDP paper (shared/METRICS.md), whose numbers
    the paper publishes. Its quirks are part of the protocol and are reproduced:

    * Q1: scores are ignored; the AP ranks predictions in input order (image order, then the order
      within an image), so reordering predictions changes the numbers.
    * Q2: one Hungarian assignment per image and class, maximising the total NIoU (float32, NaN -> 0),
      serves every IoU threshold, and serves the **absolute** IoU APs too.
    * Q3: strict tests: IoU > tau, rotation error < delta, translation error < sigma (IoU0 means IoU > 0).
    * Q4: the pose gate: only predictions whose Hungarian partner has NIoU > 0.1 enter the pose APs, in
      both families (so absolute 5deg5cm is gated by the NIoU); the others are neither TP nor FP.
    * Q5: one Hungarian assignment on rotation error + translation error (degrees + cm, or degrees + % of
      d; float32) serves every threshold pair; the two families can pair differently.
    * Q6: the rotation error's arccos is not clipped: (near-)bit-identical rotations can give NaN, which
      fails every threshold (even 360) and makes the pose assignment raise.
    * Q7: the fallback assignment after Q6 is a Hungarian on NIoU recomputed with the RTs of the kept
      predictions but the sizes of the first predictions of the unfiltered list.
    * Q8: the IoU's y sweep uses ``sym_classes``; the rotation error uses the hard-coded bottle, bowl,
      can; a mug with its gt handle hidden is y-symmetric in both.
    * Q9: the IoU is between camera-axis-aligned boxes; the symmetric sweep rotates only the prediction
      in 18 degree steps and keeps the max.
    * Q10, Q11: the NIoU normalises the RTs only (sizes as given), each object by its own scale.
    * Q12: the mean is over all categories: an absent category counts 0; a category with predictions
      but no gt has NaN IoU APs (so a NaN IoU mean) and pose APs of 0 (nothing passes its gate).
    * Q13: the IoU, NIoU and error matrices are float32, and so is the recall.
    * Q14: the degree list holds 360 twice (given + appended); "no constraint" reads the last entry.
    * Q15: input hygiene: the official code needs integer class ids and exact ``[0, 0, 0, 1]`` last RT
      rows (else it exits) and defaults a missing ``gt_handle_visibility`` to ones; here bad records raise
      InputError and the default is kept.
    * Q16: the scale-agnostic NIoU is normalised twice (bit-level only).
    * Q17: the official log prints only the means; the per-category values exist in its arrays and are
      reported here as ``per_class_percent``.

    ``protocol="lapose"`` is LaPose's evaluator (``evaluation/evaluate.py`` with its default flags,
    shared/METRICS_LAPOSE.md), the lineage of the two-stage RGB baselines' numbers:

    * L3: predictions are sorted by descending score per image and class, then matched greedily per
      threshold (each takes its best still-unmatched gt if the IoU > tau); the AP re-sorts all of a
      category's predictions by score (ties: the reverse of numpy's ascending argsort).
    * L4: only predictions matched at IoU 0.1 **of the same family** (absolute IoU for the absolute
      family) enter the pose APs; pose matching is greedy per threshold pair over gts by ascending
      rotation + translation error.
    * L1, L2: pose thresholds are inclusive (<=) and a NaN rotation error passes every one of them.
    * L6: the IoU sweep and the rotation error use the hard-coded bottle, bowl, can (+ handle-less mug);
      ``sym_classes`` is refused.
    * Lists: IoU [0.1, 0.25, 0.5, 0.75] in both families; degrees [5, 10, 360] (absolute) or [5, 10]
      (scale-agnostic), + 360; shifts as UniDP. IoU0, 25deg, 30deg, 60deg are not computed (absent).
    * The float32 IoU is compared with tau in float64 (numpy 1 semantics, LaPose's pinned numpy); this
      differs from numpy 2's float32 comparison only for an IoU exactly equal to float32(0.1).

    Differences from the official code, all for inputs it crashes on or mangles: records are checked
    (InputError) instead; ``gt_handle_visibility`` may be missing under both protocols; ``pred_bboxes``
    is not needed; values are converted to float64.

    Args:
        records: sequence of per-image dicts, in the evaluation order (the official tools use the sorted
            ``results_*.pkl`` file names).
        protocol: ``"unidp"`` or ``"lapose"``.
        categories: the category names of ids 1..C, default the six NOCS categories.
        sym_classes: ``"unidp"`` only: the categories whose IoU sweeps the prediction about y; default
            ``("bottle", "bowl", "can")`` (REAL275).
        absolute: threshold lists of the absolute family; default the protocol's.
        scale_agnostic: threshold lists of the scale-agnostic family; default the protocol's. Named
            metrics whose thresholds are not in custom lists are left out of the report.

    Returns:
        The report: ``report.scale_agnostic`` and ``report.absolute`` hold ``mean_percent``,
        ``per_class_percent`` and the AP arrays; ``report.to_dict()`` is JSON-ready.

    Raises:
        InputError: on an unknown protocol, a bad record (naming the record and key), or bad options.

    Example:
        One image, one camera predicted exactly, one mug missed:

        >>> import numpy as np
        >>> RT = np.eye(4); RT[:3, :3] *= 0.2; RT[:3, 3] = [0.0, 0.0, 1.0]
        >>> rec = {"gt_class_ids": [3, 6], "gt_RTs": [RT, RT], "gt_scales": [[0.6, 0.5, 0.6]] * 2,
        ...        "pred_class_ids": [3], "pred_RTs": [RT], "pred_scales": [[0.6, 0.5, 0.6]], "pred_scores": [0.9]}
        >>> report = evaluate([rec])
        >>> report.scale_agnostic.per_class_percent["camera"]["NIoU75"], report.scale_agnostic.mean_percent["NIoU75"]
        (100.0, 16.666666666666664)
    """
    protocol = _check_protocol(protocol)
    names = [c for c in categories] if not isinstance(categories, str) else None
    if not names or not all(isinstance(c, str) for c in names) or len(set(names)) != len(names):
        raise InputError(f"categories must be a sequence of distinct names, got {categories!r}")
    thresholds = {
        "absolute": _check_thresholds("absolute", absolute, protocol, "absolute"),
        "scale_agnostic": _check_thresholds("scale_agnostic", scale_agnostic, protocol, "scale_agnostic"),
    }
    flat = flatten_records(records, len(names), require_scores=protocol == "lapose")
    if protocol == "unidp":
        if sym_classes is None:
            sym = tuple(DEFAULT_SYM_CLASSES)
        elif isinstance(sym_classes, str) or not all(isinstance(c, str) for c in sym_classes):
            raise InputError(f"sym_classes must be a collection of category names, got {sym_classes!r}")
        else:
            sym = tuple(sym_classes)
        fams = evaluate_unidp(flat, names, sym, thresholds)
    else:
        if sym_classes is not None:
            raise InputError(
                "sym_classes must be None for protocol 'lapose' (LaPose hard-codes bottle, bowl, can), "
                f"got {sym_classes!r}"
            )
        fams = evaluate_lapose(flat, names, thresholds)
    return EvaluationReport(
        protocol=protocol,
        categories=tuple(names),
        num_images=flat.num_images,
        scale_agnostic=fams["scale_agnostic"],
        absolute=fams["absolute"],
    )
