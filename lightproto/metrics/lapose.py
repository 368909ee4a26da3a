"""The LaPose evaluation protocol: score-ranked, greedy-matched, NOCS lineage (Zhang et al., ECCV 2024).

Specified in shared/METRICS_LAPOSE.md (official code: ``lolrudy/LaPose`` at c0bce1d,
``evaluation/eval_utils_cass.py`` ``compute_degree_cm_mAP`` as called twice by ``evaluation/evaluate.py``).
Per image and class, predictions are sorted by descending score and matched greedily, separately for
every IoU threshold; those matched at IoU 0.1 of the same family are matched greedily again, separately
for every (degree, shift) pair, on ascending rotation + translation error with inclusive thresholds (a
NaN rotation error passes). The AP re-sorts a category's predictions by score over the whole set. See
:func:`lightproto.metrics.evaluate` for the list of quirks this reproduces.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..types import F64
from ._common import ROTATION_Y_SYMMETRIC, pair_symmetry, per_class_ap
from ._groups import Groups, build_pairs, group_objects
from ._records import FlatRecords
from .primitives import _box_iou, _normalize, _rotation_error_deg, _shift_error
from .report import FamilyResult, Thresholds, family_result

__all__ = ["METRIC_NAMES", "DEFAULT_THRESHOLDS", "POSE_GATE_IOU", "evaluate_lapose"]

#: The named metrics LaPose computes (IoU0, 25deg, 30deg, 60deg of the UniDP set are not computed).
METRIC_NAMES: dict[str, tuple[str, ...]] = {
    "absolute": (
        "IoU10", "IoU25", "IoU50", "IoU75", "5deg5cm", "5deg10cm", "10deg5cm", "10deg10cm", "5cm", "10cm", "5deg",
        "10deg",
    ),
    "scale_agnostic": (
        "NIoU10", "NIoU25", "NIoU50", "NIoU75", "5deg0.2d", "5deg0.5d", "10deg0.2d", "10deg0.5d", "0.2d", "0.5d",
        "5deg", "10deg",
    ),
}  # fmt: skip

#: ``evaluate.py``'s lists (``compute_degree_cm_mAP`` appends 360 and 1e5).
DEFAULT_THRESHOLDS: dict[str, Thresholds] = {
    "absolute": Thresholds(iou=(0.1, 0.25, 0.5, 0.75), degrees=(5, 10, 360), shifts=(5, 10, 1e4)),
    "scale_agnostic": Thresholds(iou=(0.1, 0.25, 0.5, 0.75), degrees=(5, 10), shifts=(5, 10, 20, 50)),
}

#: ``iou_pose_thres``: predictions matched at this IoU of the same family enter the pose APs.
POSE_GATE_IOU = 0.1


def _score_order(flat: FlatRecords, groups: Groups) -> NDArray[np.int64]:
    """Predictions grouped by (image, class), each group sorted as ``np.argsort(scores)[::-1]``."""
    assert flat.pred_score is not None  # flatten_records(require_scores=True)
    order = groups.pred_order.copy()
    for g in np.flatnonzero(groups.num_pred >= 2):
        a, b = groups.pred_start[g], groups.pred_start[g + 1]
        idx = order[a:b]
        order[a:b] = idx[np.argsort(flat.pred_score[idx])[::-1]]
    return order


def _greedy_iou(m: NDArray[np.float32], tau: F64) -> NDArray[np.bool_]:
    """Greedy IoU matching of score-sorted rows, every threshold at once: (rows, cols) -> (rows, T) matched.

    Row i walks the gts by ``np.argsort(m[i])[::-1]``, skipping NaN and already matched gts; the first
    remaining gt is matched iff its IoU > tau (the official loop's ``<`` break and ``==`` continue make
    every later gt fail too).
    """
    rows, cols = m.shape
    matched = np.zeros((len(tau), cols), dtype=bool)
    out = np.zeros((rows, len(tau)), dtype=bool)
    for i in range(rows):
        o = np.argsort(m[i])[::-1]
        v = m[i, o]
        avail = ~matched[:, o] & ~np.isnan(v)[None, :]
        first = avail.argmax(axis=1)
        ok = avail.any(axis=1) & (v[first].astype(np.float64) > tau)
        t = np.flatnonzero(ok)
        matched[t, o[first[t]]] = True
        out[i, t] = True
    return out


def _greedy_pose(th: F64, dt: F64, deg: F64, sh: F64) -> NDArray[np.bool_]:
    """Greedy pose matching of score-sorted kept rows for every (degree, shift) pair: -> (rows, D * S).

    Row a walks the gts by ``np.argsort(th[a] + dt[a])`` (NaN last) and takes the first unmatched gt that
    is not rejected by ``th > degree or dt > shift`` (so the thresholds are inclusive and NaN passes).
    """
    rows, cols = th.shape
    d_all = np.repeat(deg, len(sh))[:, None]
    s_all = np.tile(sh, len(deg))[:, None]
    matched = np.zeros((len(d_all), cols), dtype=bool)
    out = np.zeros((rows, len(d_all)), dtype=bool)
    for a in range(rows):
        o = np.argsort(th[a] + dt[a])
        avail = ~(th[a, o][None, :] > d_all) & ~(dt[a, o][None, :] > s_all) & ~matched[:, o]
        first = avail.argmax(axis=1)
        t = np.flatnonzero(avail.any(axis=1))
        matched[t, o[first[t]]] = True
        out[a, t] = True
    return out


def _run_family(
    flat: FlatRecords, groups: Groups, order: NDArray[np.int64], family: str, thresholds: Thresholds,
    categories: Sequence[str],
) -> FamilyResult:  # fmt: skip
    """One call of the official ``compute_degree_cm_mAP``: the absolute run, or the scale-agnostic one."""
    assert flat.pred_score is not None
    if family == "absolute":
        run_gt, run_pred = flat.gt_RT, flat.pred_RT
    else:  # evaluate.py normalises every RT in place between the two calls
        run_gt, run_pred = _normalize(flat.gt_RT), _normalize(flat.pred_RT)
    iou_list, deg_list, sh_list = thresholds.full_lists()
    tau = np.array([*iou_list, POSE_GATE_IOU], dtype=np.float64)  # last column: the pose gate
    deg, sh = np.array(deg_list, dtype=np.float64), np.array(sh_list, dtype=np.float64)

    pairs = build_pairs(groups, order)
    P, G = pairs.pred, pairs.gt
    iou_sym, rot_mode = pair_symmetry(flat, pairs, categories, ROTATION_Y_SYMMETRIC)
    iou = _box_iou(run_pred[P], flat.pred_size[P], run_gt[G], flat.gt_size[G], iou_sym).astype(np.float32)
    theta = _rotation_error_deg(run_pred[P], run_gt[G], rot_mode)  # float64, as LaPose stores them
    shift = _shift_error(run_pred[P], run_gt[G])

    n_pred = len(flat.pred_class)
    n_tau, n_pose = len(iou_list), len(deg) * len(sh)
    iou_tp = np.zeros((n_pred, n_tau), dtype=bool)
    kept = np.zeros(n_pred, dtype=bool)
    pose_tp = np.zeros((n_pred, n_pose), dtype=bool)
    d_all, s_all = np.repeat(deg, len(sh)), np.tile(sh, len(deg))

    n_p, n_g = groups.num_pred, groups.num_gt
    one = np.flatnonzero((n_p == 1) & (n_g == 1))
    k = pairs.start[one]
    p = pairs.pred[k]
    matched = iou[k].astype(np.float64)[:, None] > tau[None, :]
    iou_tp[p] = matched[:, :n_tau]
    gate = matched[:, -1]
    kept[p[gate]] = True
    kg = k[gate]
    pose_tp[p[gate]] = ~(theta[kg][:, None] > d_all[None, :]) & ~(shift[kg][:, None] > s_all[None, :])

    for g in np.flatnonzero((n_p >= 1) & (n_g >= 1) & ~((n_p == 1) & (n_g == 1))):
        s, e, rows, cols = pairs.start[g], pairs.start[g + 1], int(n_p[g]), int(n_g[g])
        preds = order[groups.pred_start[g] : groups.pred_start[g + 1]]
        m = _greedy_iou(iou[s:e].reshape(rows, cols), tau)
        iou_tp[preds] = m[:, :n_tau]
        kept_rows = np.flatnonzero(m[:, -1])
        if len(kept_rows) == 0:
            continue
        kept[preds[kept_rows]] = True
        th = theta[s:e].reshape(rows, cols)[kept_rows]
        dt = shift[s:e].reshape(rows, cols)[kept_rows]
        pose_tp[preds[kept_rows]] = _greedy_pose(th, dt, deg, sh)

    score = flat.pred_score
    num_gt = np.bincount(flat.gt_class, minlength=len(categories)).astype(np.int64)
    num_pr = np.bincount(flat.pred_class, minlength=len(categories)).astype(np.int64)
    ranked, ranked_kept = [], []
    for c in range(len(categories)):
        acc = order[flat.pred_class[order] == c]  # accumulation order: images, then score order
        ranked.append(acc[np.argsort(score[acc])[::-1]])
        acc_k = acc[kept[acc]]
        ranked_kept.append(acc_k[np.argsort(score[acc_k])[::-1]])
    pose_ap = per_class_ap(pose_tp, ranked_kept, num_gt).reshape(len(categories), len(deg), len(sh))
    return family_result(
        family,
        categories,
        METRIC_NAMES[family],
        thresholds,
        per_class_ap(iou_tp, ranked, num_gt),
        pose_ap,
        num_gt,
        num_pr,
    )


def evaluate_lapose(
    flat: FlatRecords, categories: Sequence[str], thresholds: dict[str, Thresholds]
) -> dict[str, FamilyResult]:
    """Both families of the LaPose protocol on validated records (see :func:`lightproto.metrics.evaluate`)."""
    groups = group_objects(flat, len(categories))
    order = _score_order(flat, groups)
    return {
        fam: _run_family(flat, groups, order, fam, thresholds[fam], categories)
        for fam in ("absolute", "scale_agnostic")
    }
