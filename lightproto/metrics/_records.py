"""Validation of per-image result records and their concatenation into flat arrays.

A record is one image in the NOCS result-pickle layout (shared/METRICS.md §1):
``gt_class_ids`` (N,) 1-based, ``gt_RTs`` (N, 4, 4), ``gt_scales`` (N, 3) canonical sizes,
``gt_handle_visibility`` (N,) 0/1 (optional: ones), ``pred_class_ids`` (M,), ``pred_RTs`` (M, 4, 4),
``pred_scales`` (M, 3), ``pred_scores`` (M,). Other keys (``pred_bboxes``, ``image_path``...) are ignored.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, describe
from ..types import F64

__all__ = ["FlatRecords", "flatten_records"]

I64 = NDArray[np.int64]

_REQUIRED = ("gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_RTs", "pred_scales")


@dataclass(frozen=True, eq=False)
class FlatRecords:
    """All objects of all images, concatenated in image order then input order.

    Attributes:
        num_images: number of records.
        gt_image, pred_image: (Ng,), (Np,) int64 record index of each object.
        gt_class, pred_class: (Ng,), (Np,) int64 **0-based** category index.
        gt_RT, pred_RT: (Ng, 4, 4), (Np, 4, 4) float64.
        gt_size, pred_size: (Ng, 3), (Np, 3) float64 canonical extents.
        gt_hv: (Ng,) bool, handle visible (True for every record without the key).
        pred_score: (Np,) float64, or None when a record has no ``pred_scores``.
    """

    num_images: int
    gt_image: I64
    gt_class: I64
    gt_RT: F64
    gt_size: F64
    gt_hv: NDArray[np.bool_]
    pred_image: I64
    pred_class: I64
    pred_RT: F64
    pred_size: F64
    pred_score: F64 | None


def _array(record: Mapping[str, Any], key: str, where: str, tail: tuple[int, ...]) -> np.ndarray:
    value = record[key]
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}[{key!r}] must be a numeric array, got {describe(value)}") from None
    if a.size == 0:
        return a.reshape((0, *tail))
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
        shape = "(N" + "".join(f", {t}" for t in tail) + (",)" if not tail else ")")
        raise InputError(f"{where}[{key!r}] must have shape {shape}, got shape {a.shape}")
    return a


def _check_values(kind: str, image: I64, cls: F64, RT: F64, size: F64, num_classes: int) -> None:
    """Vectorised value checks on one side (gt or pred) of the concatenated records."""
    key = f"{kind}_class_ids"
    bad = (cls != np.round(cls)) | (cls < 1) | (cls > num_classes) | ~np.isfinite(cls)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"records[{image[i]}][{key!r}] must hold 1-based integer class ids in [1, {num_classes}], got {cls[i]}"
        )
    key = f"{kind}_RTs"
    bad = ~np.isfinite(RT).all(axis=(1, 2))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"records[{image[i]}][{key!r}] must be finite, got NaN or inf")
    bad = ~(RT[:, 3, :] == np.array([0.0, 0.0, 0.0, 1.0])).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"records[{image[i]}][{key!r}] must have the last row exactly [0, 0, 0, 1], got {RT[i, 3].tolist()}"
        )
    det = np.linalg.det(RT[:, :3, :3]) if len(RT) else np.zeros(0)
    bad = ~(det > 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"records[{image[i]}][{key!r}] must be [[s*R, t], [0, 0, 0, 1]] with s > 0 (det > 0), got det {det[i]:.3g}"
        )
    key = f"{kind}_scales"
    bad = ~(np.isfinite(size) & (size > 0)).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"records[{image[i]}][{key!r}] must be finite sizes > 0, got {size[i].tolist()}")


def flatten_records(records: Any, num_classes: int, require_scores: bool) -> FlatRecords:
    """Check every record and concatenate them.

    Args:
        records: a sequence of mappings in the NOCS result-pickle layout.
        num_classes: number of categories; class ids must lie in [1, num_classes].
        require_scores: whether ``pred_scores`` is required (protocols that rank by score).

    Returns:
        The concatenated objects.

    Raises:
        InputError: naming the record and key of the first problem: a missing key, a wrong shape,
            lengths that disagree, a non-integer or out-of-range class id, a non-finite value, an RT
            whose last row is not exactly [0, 0, 0, 1] or whose det is not positive, a size <= 0.
    """
    if isinstance(records, Mapping) or not isinstance(records, Sequence) or isinstance(records, (str, bytes)):
        raise InputError(f"records must be a sequence of per-image dicts, got {describe(records)}")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("gc", "grt", "gs", "ghv", "pc", "prt", "ps", "psc")}
    has_scores = True
    for idx, rec in enumerate(records):
        where = f"records[{idx}]"
        if not isinstance(rec, Mapping):
            raise InputError(f"{where} must be a dict in the NOCS result layout, got {describe(rec)}")
        missing = [k for k in _REQUIRED if k not in rec]
        if require_scores and "pred_scores" not in rec:
            missing.append("pred_scores")
        if missing:
            raise InputError(f"{where} must have the keys {list(_REQUIRED)}, missing {missing}")
        gc = _array(rec, "gt_class_ids", where, ())
        grt = _array(rec, "gt_RTs", where, (4, 4))
        gs = _array(rec, "gt_scales", where, (3,))
        pc = _array(rec, "pred_class_ids", where, ())
        prt = _array(rec, "pred_RTs", where, (4, 4))
        ps = _array(rec, "pred_scales", where, (3,))
        for key, arr, n in (("gt_RTs", grt, len(gc)), ("gt_scales", gs, len(gc))):
            if len(arr) != n:
                raise InputError(f"{where}[{key!r}] must have {n} rows like gt_class_ids, got {len(arr)}")
        for key, arr, n in (("pred_RTs", prt, len(pc)), ("pred_scales", ps, len(pc))):
            if len(arr) != n:
                raise InputError(f"{where}[{key!r}] must have {n} rows like pred_class_ids, got {len(arr)}")
        if "gt_handle_visibility" in rec:
            hv = _array(rec, "gt_handle_visibility", where, ())
            if len(hv) != len(gc):
                raise InputError(
                    f"{where}['gt_handle_visibility'] must have {len(gc)} entries like gt_class_ids, got {len(hv)}"
                )
            if not np.isin(hv, (0.0, 1.0)).all():
                raise InputError(f"{where}['gt_handle_visibility'] must hold 0 or 1, got {hv.tolist()}")
        else:
            hv = np.ones(len(gc))
        if "pred_scores" in rec:
            sc = _array(rec, "pred_scores", where, ())
            if len(sc) != len(pc):
                raise InputError(
                    f"{where}['pred_scores'] must have {len(pc)} entries like pred_class_ids, got {len(sc)}"
                )
            if not np.isfinite(sc).all():
                raise InputError(f"{where}['pred_scores'] must be finite, got {sc.tolist()}")
            parts["psc"].append(sc)
        else:
            has_scores = False
        for k, a in zip(("gc", "grt", "gs", "ghv", "pc", "prt", "ps"), (gc, grt, gs, hv, pc, prt, ps), strict=True):
            parts[k].append(a)
    n_img = len(parts["gc"])
    gt_image = np.repeat(np.arange(n_img, dtype=np.int64), [len(a) for a in parts["gc"]])
    pred_image = np.repeat(np.arange(n_img, dtype=np.int64), [len(a) for a in parts["pc"]])

    def cat(key: str, tail: tuple[int, ...]) -> np.ndarray:
        return np.concatenate(parts[key]) if parts[key] else np.zeros((0, *tail))

    gc_all, grt_all, gs_all = cat("gc", ()), cat("grt", (4, 4)), cat("gs", (3,))
    pc_all, prt_all, ps_all = cat("pc", ()), cat("prt", (4, 4)), cat("ps", (3,))
    _check_values("gt", gt_image, gc_all, grt_all, gs_all, num_classes)
    _check_values("pred", pred_image, pc_all, prt_all, ps_all, num_classes)
    return FlatRecords(
        num_images=n_img,
        gt_image=gt_image,
        gt_class=gc_all.astype(np.int64) - 1,
        gt_RT=np.ascontiguousarray(grt_all),
        gt_size=np.ascontiguousarray(gs_all),
        gt_hv=cat("ghv", ()) != 0,
        pred_image=pred_image,
        pred_class=pc_all.astype(np.int64) - 1,
        pred_RT=np.ascontiguousarray(prt_all),
        pred_size=np.ascontiguousarray(ps_all),
        pred_score=cat("psc", ()) if has_scores else None,
    )
