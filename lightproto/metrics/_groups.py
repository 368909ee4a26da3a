"""Grouping of the flat objects by (image, class) and the (prediction, gt) pairs of every group.

Both protocols match predictions to gts only inside one image and one class. Everything that can be
computed per pair (IoU, pose errors) is computed once for all pairs of all groups, vectorised; only the
assignment itself loops over groups.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._records import FlatRecords

__all__ = ["Groups", "group_objects", "build_pairs", "Pairs"]

I64 = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Groups:
    """Objects grouped by ``key = image * num_classes + class``, groups in ascending key order.

    Attributes:
        key: (G,) int64 group keys (so groups are in image order, then class order).
        cls: (G,) int64 0-based class of each group.
        pred_order: (Np,) indices into the predictions, grouped; input order inside a group.
        pred_start: (G + 1,) group boundaries in ``pred_order``.
        gt_order: (Ng,) indices into the gts, grouped; input order inside a group.
        gt_start: (G + 1,) group boundaries in ``gt_order``.
    """

    key: I64
    cls: I64
    pred_order: I64
    pred_start: I64
    gt_order: I64
    gt_start: I64

    @property
    def num_pred(self) -> I64:
        """(G,) predictions per group."""
        return np.diff(self.pred_start)

    @property
    def num_gt(self) -> I64:
        """(G,) gts per group."""
        return np.diff(self.gt_start)


@dataclass(frozen=True, eq=False)
class Pairs:
    """Every (prediction, gt) pair of every group, group by group, prediction-major.

    The pairs of group g are ``start[g]:start[g + 1]`` and reshape to ``(num_pred[g], num_gt[g])``,
    rows in the order of the prediction order the pairs were built from.
    """

    pred: I64
    gt: I64
    group: I64
    start: I64


def group_objects(flat: FlatRecords, num_classes: int) -> Groups:
    """Group predictions and gts by (image, class); a stable sort keeps the input order inside a group."""
    pk = flat.pred_image * num_classes + flat.pred_class
    gk = flat.gt_image * num_classes + flat.gt_class
    keys = np.unique(np.concatenate([pk, gk]))
    pred_order = np.argsort(pk, kind="stable")
    gt_order = np.argsort(gk, kind="stable")
    pred_start = np.searchsorted(pk[pred_order], keys, side="left")
    gt_start = np.searchsorted(gk[gt_order], keys, side="left")
    return Groups(
        key=keys,
        cls=keys % num_classes,
        pred_order=pred_order,
        pred_start=np.append(pred_start, len(pk)).astype(np.int64),
        gt_order=gt_order,
        gt_start=np.append(gt_start, len(gk)).astype(np.int64),
    )


def build_pairs(groups: Groups, pred_order: I64 | None = None) -> Pairs:
    """All (prediction, gt) pairs of every group, vectorised.

    Args:
        groups: the grouping.
        pred_order: an alternative prediction order with the same group boundaries (e.g. sorted by score
            inside each group); default ``groups.pred_order``.
    """
    order = groups.pred_order if pred_order is None else pred_order
    n_p, n_g = groups.num_pred, groups.num_gt
    count = n_p * n_g
    start = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
    g = np.repeat(np.arange(len(count), dtype=np.int64), count)
    k = np.arange(start[-1], dtype=np.int64) - start[g]
    ng = n_g[g]
    i, j = k // np.maximum(ng, 1), k % np.maximum(ng, 1)
    return Pairs(
        pred=order[groups.pred_start[g] + i],
        gt=groups.gt_order[groups.gt_start[g] + j],
        group=g,
        start=start,
    )
