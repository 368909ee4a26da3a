"""The UniDP evaluation protocol: the official evaluator of Fischer, Zhang, Ilg (ICCV 2025), quirks included.

Specified in shared/METRICS.md (official code: ``Fischer-Tom/unified-detection-and-pose-estimation`` at
8474dad, ``src/uni_dp/tools/evaluator.py``, ``run_evaluation``). Per image and class, one Hungarian
assignment on the NIoU matrix serves every IoU threshold of both families; predictions whose partner has
NIoU > 0.1 enter a second Hungarian assignment on ``rotation error + translation error``, which serves
every pose threshold pair; the AP is VOC all-point over the predictions **in input order** (scores are
never read). See :func:`lightproto.metrics.evaluate` for the list of quirks this reproduces.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..types import F64
from ._common import pair_symmetry, per_class_ap
from ._groups import Groups, Pairs, build_pairs, group_objects
from ._records import FlatRecords
from .primitives import _box_iou, _normalize, _rotation_error_deg, _shift_error
from .report import FamilyResult, Thresholds, family_result

__all__ = ["METRIC_NAMES", "DEFAULT_THRESHOLDS", "DEFAULT_SYM_CLASSES", "POSE_GATE_NIOU", "evaluate_unidp"]

#: The named metrics of the official ``write_eval_logs`` (plus IoU0 / NIoU10, present in its arrays).
METRIC_NAMES: dict[str, tuple[str, ...]] = {
    "absolute": (
        "IoU0", "IoU10", "IoU25", "IoU50", "IoU75", "5deg5cm", "5deg10cm", "10deg5cm", "10deg10cm", "5cm", "10cm",
        "5deg", "10deg", "25deg", "30deg", "60deg",
    ),
    "scale_agnostic": (
        "NIoU10", "NIoU25", "NIoU50", "NIoU75", "5deg0.2d", "5deg0.5d", "10deg0.2d", "10deg0.5d", "0.2d", "0.5d",
        "5deg", "10deg", "25deg", "30deg", "60deg",
    ),
}  # fmt: skip

#: ``run_evaluation``'s threshold lists (360 and 1e5 are appended by ``compute_mAP``).
DEFAULT_THRESHOLDS: dict[str, Thresholds] = {
    "absolute": Thresholds(iou=(0.0, 0.1, 0.25, 0.5, 0.75), degrees=(5, 10, 25, 30, 60, 360), shifts=(5, 10, 1e4)),
    "scale_agnostic": Thresholds(iou=(0.1, 0.25, 0.5, 0.75), degrees=(5, 10, 25, 30, 60, 360), shifts=(5, 10, 20, 50)),
}

#: ``sym_classes`` of REAL275 (the IoU's y sweep; the rotation error has its own hard-coded list).
DEFAULT_SYM_CLASSES = ("bottle", "bowl", "can")

#: A prediction enters the pose APs iff its Hungarian partner has NIoU > this (both families).
POSE_GATE_NIOU = 0.1


def _pose_tp(theta: NDArray[np.float32], shift: NDArray[np.float32], deg: F64, sh: F64) -> NDArray[np.bool_]:
    """(n,) float32 errors of assigned pairs -> (n, n_deg, n_shift) TP flags: theta < deg and shift < sh (NaN fails)."""
    return (theta[:, None, None] < deg[None, :, None]) & (shift[:, None, None] < sh[None, None, :])


def _fallback_niou(
    norm_pred: F64, norm_gt: F64, flat: FlatRecords, preds: NDArray[np.int64], kept_rows: NDArray[np.int64],
    gts: NDArray[np.int64], iou_sym_row: NDArray[np.bool_],
) -> NDArray[np.float32]:  # fmt: skip
    """Quirk Q7: the NIoU of the kept predictions' RTs with the sizes of the *first* predictions of the group.

    The official code filters the kept predictions' RTs but not their sizes, so kept prediction ``a`` is
    paired with the size of prediction ``a`` of the unfiltered list. No NaN replacement.
    """
    na, ng = len(kept_rows), len(gts)
    a = np.repeat(np.arange(na), ng)
    j = np.tile(np.arange(ng), na)
    m = _box_iou(
        norm_pred[preds[kept_rows[a]]], flat.pred_size[preds[a]], norm_gt[gts[j]], flat.gt_size[gts[j]], iou_sym_row[j]
    )
    return m.astype(np.float32).reshape(na, ng)


def _run_family(
    flat: FlatRecords,
    groups: Groups,
    pairs: Pairs,
    family: str,
    thresholds: Thresholds,
    categories: Sequence[str],
    sym_classes: Collection[str],
) -> FamilyResult:
    """One call of the official ``compute_mAP``: the absolute run, or the scale-agnostic one."""
    if family == "absolute":
        run_gt, run_pred = flat.gt_RT, flat.pred_RT
    else:  # run_evaluation normalises every RT before compute_mAP
        run_gt, run_pred = _normalize(flat.gt_RT), _normalize(flat.pred_RT)
    # compute_mAP normalises (again, in the scale-agnostic run) for the NIoU matrix (quirk Q16)
    norm_gt, norm_pred = _normalize(run_gt), _normalize(run_pred)
    tau, deg, sh = (np.array(v, dtype=np.float64) for v in thresholds.full_lists())

    P, G = pairs.pred, pairs.gt
    iou_sym, rot_mode = pair_symmetry(flat, pairs, categories, sym_classes)
    sizes_p, sizes_g = flat.pred_size[P], flat.gt_size[G]
    niou = np.nan_to_num(_box_iou(norm_pred[P], sizes_p, norm_gt[G], sizes_g, iou_sym).astype(np.float32), nan=0.0)
    iou = _box_iou(run_pred[P], sizes_p, run_gt[G], sizes_g, iou_sym).astype(np.float32)
    theta = _rotation_error_deg(run_pred[P], run_gt[G], rot_mode).astype(np.float32)
    shift = _shift_error(run_pred[P], run_gt[G]).astype(np.float32)

    n_pred = len(flat.pred_class)
    iou_tp = np.zeros((n_pred, len(tau)), dtype=bool)
    kept = np.zeros(n_pred, dtype=bool)
    pose_tp = np.zeros((n_pred, len(deg), len(sh)), dtype=bool)

    n_p, n_g = groups.num_pred, groups.num_gt
    # 1 x 1 groups: the assignment is the only pair; vectorised.
    one = np.flatnonzero((n_p == 1) & (n_g == 1))
    k = pairs.start[one]
    p = pairs.pred[k]
    iou_tp[p] = iou[k][:, None] > tau[None, :]
    gate = niou[k] > POSE_GATE_NIOU
    kept[p[gate]] = True
    pose_tp[p[gate]] = _pose_tp(theta[k[gate]], shift[k[gate]], deg, sh)

    for g in np.flatnonzero((n_p >= 1) & (n_g >= 1) & ~((n_p == 1) & (n_g == 1))):
        s, e, rows, cols = pairs.start[g], pairs.start[g + 1], int(n_p[g]), int(n_g[g])
        preds = groups.pred_order[groups.pred_start[g] : groups.pred_start[g + 1]]
        mn = niou[s:e].reshape(rows, cols)
        r, c = linear_sum_assignment(-mn)  # quirk Q2: one assignment on NIoU for every tau
        iou_tp[preds[r]] = iou[s:e].reshape(rows, cols)[r, c][:, None] > tau[None, :]
        kept_rows = np.sort(r[mn[r, c] > POSE_GATE_NIOU])  # quirk Q4: NIoU gate, in input order
        if len(kept_rows) == 0:
            continue
        kept[preds[kept_rows]] = True
        th = theta[s:e].reshape(rows, cols)[kept_rows]
        dt = shift[s:e].reshape(rows, cols)[kept_rows]
        try:  # quirk Q5: one assignment on degrees + cm (or % of d) for every threshold pair
            r2, c2 = linear_sum_assignment(dt + th)
        except ValueError:  # quirk Q6: a NaN rotation error makes it raise; quirk Q7: the fallback
            gts = groups.gt_order[groups.gt_start[g] : groups.gt_start[g + 1]]
            sym_row = iou_sym[s:e].reshape(rows, cols)[0]
            r2, c2 = linear_sum_assignment(-_fallback_niou(norm_pred, norm_gt, flat, preds, kept_rows, gts, sym_row))
        pose_tp[preds[kept_rows[r2]]] = _pose_tp(th[r2, c2], dt[r2, c2], deg, sh)

    classes = range(len(categories))
    num_gt = np.bincount(flat.gt_class, minlength=len(categories)).astype(np.int64)
    num_pr = np.bincount(flat.pred_class, minlength=len(categories)).astype(np.int64)
    # quirk Q1: no score ranking; the ranked list is the input order (images, then within an image)
    ranked = [np.flatnonzero(flat.pred_class == c) for c in classes]
    ranked_kept = [np.flatnonzero((flat.pred_class == c) & kept) for c in classes]
    return family_result(
        family,
        categories,
        METRIC_NAMES[family],
        thresholds,
        per_class_ap(iou_tp, ranked, num_gt),
        per_class_ap(pose_tp, ranked_kept, num_gt),
        num_gt,
        num_pr,
    )


def evaluate_unidp(
    flat: FlatRecords,
    categories: Sequence[str],
    sym_classes: Collection[str],
    thresholds: dict[str, Thresholds],
) -> dict[str, FamilyResult]:
    """Both families of the UniDP protocol on validated records (see :func:`lightproto.metrics.evaluate`)."""
    groups = group_objects(flat, len(categories))
    pairs = build_pairs(groups)
    return {
        fam: _run_family(flat, groups, pairs, fam, thresholds[fam], categories, sym_classes)
        for fam in ("absolute", "scale_agnostic")
    }
