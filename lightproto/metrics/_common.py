"""Pieces shared by both protocols: per-pair symmetry modes and the per-category AP of flag arrays."""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
from numpy.typing import NDArray

from ..types import F64
from ._groups import Pairs
from ._records import FlatRecords
from .primitives import _average_precision

__all__ = ["pair_symmetry", "per_class_ap", "ROTATION_Y_SYMMETRIC", "ROTATION_FLIP_SYMMETRIC"]

#: Categories whose rotation error is the angle between the y axes. Hard-coded by name in both
#: evaluators (independent of their ``sym_classes``), plus a mug whose gt handle is hidden.
ROTATION_Y_SYMMETRIC = ("bottle", "can", "bowl")

#: Categories whose rotation error is the minimum over a 180 degree flip about y (none in REAL275).
ROTATION_FLIP_SYMMETRIC = ("phone", "eggbox", "glue")

_AP_COLUMNS = 1024  # threshold columns per AP batch: bounds memory for dense sweeps


def _ids(categories: Sequence[str], names: Collection[str]) -> NDArray[np.int64]:
    return np.array([i for i, c in enumerate(categories) if c in names], dtype=np.int64)


def pair_symmetry(
    flat: FlatRecords, pairs: Pairs, categories: Sequence[str], iou_symmetric: Collection[str]
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """Per pair: whether the IoU sweeps the prediction about y, and the rotation-error mode (0/1/2).

    Both are decided by the gt: its category, and for ``mug`` its handle visibility (a hidden handle
    makes a mug y-symmetric for the IoU and the rotation error alike).
    """
    cls = flat.gt_class[pairs.gt]
    hidden_mug = np.isin(cls, _ids(categories, {"mug"})) & ~flat.gt_hv[pairs.gt]
    iou_sym = np.isin(cls, _ids(categories, iou_symmetric)) | hidden_mug
    rot_y = np.isin(cls, _ids(categories, ROTATION_Y_SYMMETRIC)) | hidden_mug
    rot_flip = np.isin(cls, _ids(categories, ROTATION_FLIP_SYMMETRIC))
    mode = np.where(rot_y, 1, np.where(rot_flip, 2, 0)).astype(np.int64)
    return iou_sym, mode


def ap_columns(flags: NDArray[np.bool_], num_gt: int) -> F64:
    """:func:`_average_precision` over (n, T) flags, in column batches."""
    T = flags.shape[1]
    out = np.empty(T)
    for a in range(0, T, _AP_COLUMNS):
        out[a : a + _AP_COLUMNS] = _average_precision(flags[:, a : a + _AP_COLUMNS], num_gt)
    return out


def per_class_ap(flags: NDArray[np.bool_], ranked: Sequence[NDArray[np.int64]], num_gt: NDArray[np.int64]) -> F64:
    """AP per category: ``flags`` (Np, *T) per prediction, ``ranked[c]`` the ranked prediction indices of c.

    Returns:
        (C, *T) float64.
    """
    tail = flags.shape[1:]
    width = int(np.prod(tail)) if tail else 1
    out = np.empty((len(ranked), width))
    for c, idx in enumerate(ranked):
        out[c] = ap_columns(flags[idx].reshape(len(idx), width), int(num_gt[c]))
    return out.reshape((len(ranked), *tail))
