"""Per-pair primitives of the NOCS-lineage evaluators: scale, normalisation, box IoU, pose errors.

Every function takes 4x4 ``RT = [[s*R, t], [0, 0, 0, 1]]`` matrices (object -> camera, t in metres,
``s > 0`` the object scale) and canonical box extents ``size`` (the metric box is ``s * size``), as in
the NOCS result pickles. They accept one pair (``(4, 4)`` and ``(3,)``) or a batch of pairs
(``(N, 4, 4)`` and ``(N, 3)``) and return a float or an ``(N,)`` array. All are vectorised numpy.

The definitions are those of the UniDP and LaPose evaluators (shared/METRICS.md §2,
shared/METRICS_LAPOSE.md §3), which agree bit for bit on these primitives:

* the scale always comes from ``cbrt(det(RT[:3, :3]))``, never from the size vector;
* the IoU is between **camera-axis-aligned** boxes enclosing the rotated boxes, not an oriented-box IoU;
* the symmetric IoU rotates only the prediction about its own y axis, in 20 steps of 18 degrees;
* the rotation error is an **unclipped** ``arccos``: rounding can push the cosine of (near-)identical
  rotations past 1, which gives NaN (the evaluators' quirk Q6 / L1; pass ``clip=True`` to avoid it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, describe
from ..types import F64
from ..validation import as_flags

__all__ = [
    "Y_SYMMETRY_STEPS",
    "rt_scale",
    "normalize_rt",
    "box_iou",
    "rotation_error_deg",
    "shift_error",
    "average_precision",
]

#: Number of prediction rotations about y tried by the symmetric IoU (18 degree steps, k = 0 included).
Y_SYMMETRY_STEPS = 20

#: Names of the rotation-error symmetry modes: "none" (full rotation), "y" (angle between the y axes:
#: bottle, bowl, can, handle-less mug), "flip" (minimum over a 180 degree flip about y: phone, eggbox, glue).
ROTATION_SYMMETRY_MODES = ("none", "y", "flip")

_FLIP = np.array([-1.0, 1.0, -1.0])

_SWEEP_CHUNK = 32768  # pairs per batch of the symmetric IoU sweep (about 50 MB of intermediates)


# --------------------------------------------------------------------------------------------- guards
def _as_rts(x: ArrayLike, name: str) -> tuple[F64, bool]:
    """``x`` as an (N, 4, 4) float64 array; the flag says whether a single (4, 4) was given."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a (4, 4) or (N, 4, 4) numeric array, got {describe(x)}") from None
    single = a.ndim == 2
    if single:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (4, 4):
        raise InputError(f"{name} must be a (4, 4) or (N, 4, 4) array, got shape {np.shape(x)}")
    return a, single


def _as_sizes(x: ArrayLike, name: str, n: int) -> F64:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a (3,) or (N, 3) numeric array, got {describe(x)}") from None
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} must be a (3,) or (N, 3) array, got shape {np.shape(x)}")
    if a.shape[0] != n:
        if a.shape[0] != 1:
            raise InputError(f"{name} must have {n} rows like the RTs, got {a.shape[0]}")
        a = np.broadcast_to(a, (n, 3))
    return a


def _pair_count(a: F64, b: F64, name_a: str, name_b: str) -> int:
    if a.shape[0] != b.shape[0] and a.shape[0] != 1 and b.shape[0] != 1:
        raise InputError(f"{name_a} and {name_b} must hold the same number of RTs, got {a.shape[0]} and {b.shape[0]}")
    return max(a.shape[0], b.shape[0])


def _out(v: np.ndarray, single: bool) -> float | F64:
    return float(v[0]) if single else v


# --------------------------------------------------------------------------------------------- scale
def rt_scale(RT: ArrayLike) -> float | F64:
    """The object scale of an RT: ``cbrt(det(RT[:3, :3]))``.

    Args:
        RT: (4, 4) or (N, 4, 4) float64, ``[[s*R, t], [0, 0, 0, 1]]``.

    Returns:
        float or (N,) float64, the scale ``s`` (metres for a metric RT: the box diagonal when the
        canonical size has unit norm).

    Example:
        >>> RT = np.diag([0.5, 0.5, 0.5, 1.0])
        >>> round(rt_scale(RT), 12)  # cbrt(det) rounds differently by LAPACK kernel
        0.5
    """
    a, single = _as_rts(RT, "RT")
    return _out(np.cbrt(np.linalg.det(a[:, :3, :3])), single)


def normalize_rt(RT: ArrayLike) -> F64:
    """Divide the top 3x4 block of an RT by its own scale: ``[[R, t/s], [0, 0, 0, 1]]``.

    This is the normalisation of the scale-agnostic metrics: rotation and translation are divided by
    the object's own scale (so the prediction by ``s_pred`` and the gt by ``s_gt``); sizes are not touched.

    Args:
        RT: (4, 4) or (N, 4, 4) float64.

    Returns:
        An array of the same shape, float64.

    Example:
        >>> RT = np.diag([2.0, 2.0, 2.0, 1.0]); RT[:3, 3] = [0.2, 0.0, 1.0]
        >>> normalize_rt(RT)[:3, 3]
        array([0.1, 0. , 0.5])
    """
    a, single = _as_rts(RT, "RT")
    out = _normalize(a)
    return out[0] if single else out


def _normalize(a: F64) -> F64:
    """Unchecked :func:`normalize_rt` on (N, 4, 4), with the evaluators' exact arithmetic."""
    s = np.cbrt(np.linalg.det(a[:, :3, :3]))
    out = a.copy()
    out[:, :3, :] = a[:, :3, :] / s[:, None, None]
    return out


# --------------------------------------------------------------------------------------------- IoU
def _y_spin_cos_sin() -> tuple[F64, F64]:
    """(20,) cos and sin of the prediction spins 2*pi*k/20, k = 0..19 (the evaluators' ``Ry``)."""
    a = np.array([2 * math.pi * k / float(Y_SYMMETRY_STEPS) for k in range(Y_SYMMETRY_STEPS)])
    return np.cos(a), np.sin(a)


def _iou_from_extents(t_1: F64, ext_1: F64, lo_2: F64, hi_2: F64) -> F64:
    """IoU of the axis-aligned box ``t_1 +- ext_1`` with ``[lo_2, hi_2]``; leading dims broadcast, last is 3."""
    lo_1, hi_1 = t_1 - ext_1, t_1 + ext_1
    d = np.minimum(hi_1, hi_2) - np.maximum(lo_1, lo_2)
    inter = np.where(d.min(axis=-1) < 0, 0.0, np.prod(d, axis=-1))
    union = np.prod(hi_1 - lo_1, axis=-1) + np.prod(hi_2 - lo_2, axis=-1) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return inter / union


def _half_extents(lin: F64, half: F64) -> F64:
    """Half extents of the camera-axis-aligned box enclosing ``lin @ (+-half)``: ``|lin| @ half``, (N, 3)."""
    return (
        np.abs(lin[:, :, 0]) * half[:, 0:1] + np.abs(lin[:, :, 1]) * half[:, 1:2] + np.abs(lin[:, :, 2]) * half[:, 2:3]
    )


def _box_iou(pred_RT: F64, pred_size: F64, gt_RT: F64, gt_size: F64, symmetric: NDArray[np.bool_]) -> F64:
    """Unchecked :func:`box_iou` on (N, 4, 4), (N, 3) arrays and an (N,) symmetric mask.

    The enclosing box of a posed box is ``t +- |s R| @ (size / 2)``: the per-axis extreme of the 8 mapped
    corners. The y sweep right-multiplies the prediction by ``Ry``, which mixes its columns 0 and 2 only.
    """
    n = pred_RT.shape[0]
    gt_ext = _half_extents(gt_RT[:, :3, :3], gt_size / 2)
    lo_2, hi_2 = gt_RT[:, :3, 3] - gt_ext, gt_RT[:, :3, 3] + gt_ext
    out = np.zeros(n)
    # Pairs that cannot overlap under any spin: |lin_i . h| <= ||lin_i|| ||h|| bounds the prediction's
    # half extent on axis i for every y spin (a spin keeps the row norms), so a centre distance beyond
    # bound + gt extent gives inter = 0 and IoU exactly 0, as the full computation would.
    bound = np.linalg.norm(pred_RT[:, :3, :3], axis=2) * np.linalg.norm(pred_size / 2, axis=1)[:, None]
    gap = np.abs(pred_RT[:, :3, 3] - gt_RT[:, :3, 3]) - gt_ext
    apart = (gap > (bound + gt_ext) * 1e-6 + bound).any(axis=1)
    plain = ~symmetric & ~apart
    symmetric = symmetric & ~apart
    if plain.any():
        ext = _half_extents(pred_RT[plain, :3, :3], pred_size[plain] / 2)
        out[plain] = _iou_from_extents(pred_RT[plain, :3, 3], ext, lo_2[plain], hi_2[plain])
    cos, sin = _y_spin_cos_sin()
    for a in range(0, n, _SWEEP_CHUNK):  # chunks bound the (pairs, 20, 3) intermediates
        idx = a + np.flatnonzero(symmetric[a : a + _SWEEP_CHUNK])
        if len(idx) == 0:
            continue
        lin, h = pred_RT[idx, None, :3, :3], pred_size[idx, None, :] / 2  # (Ns, 1, 3, 3), (Ns, 1, 3)
        col_0 = cos[:, None] * lin[..., 0] - sin[:, None] * lin[..., 2]  # (Ns, 20, 3): columns of lin @ Ry
        col_2 = sin[:, None] * lin[..., 0] + cos[:, None] * lin[..., 2]
        ext = np.abs(col_0) * h[..., 0:1] + np.abs(lin[..., 1]) * h[..., 1:2] + np.abs(col_2) * h[..., 2:3]
        ious = _iou_from_extents(pred_RT[idx, None, :3, 3], ext, lo_2[idx, None], hi_2[idx, None])
        # The evaluators keep a running Python max starting at 0: NaN never wins.
        out[idx] = np.max(np.where(np.isnan(ious), 0.0, ious), axis=1, initial=0.0)
    return out


def box_iou(
    pred_RT: ArrayLike,
    pred_size: ArrayLike,
    gt_RT: ArrayLike,
    gt_size: ArrayLike,
    symmetric: ArrayLike | bool = False,
) -> float | F64:
    """3D IoU of the camera-axis-aligned boxes that enclose two posed boxes (the NOCS "3D IoU").

    Each box ``(+-size/2)`` is mapped by its RT; the per-camera-axis min and max of its 8 corners give an
    axis-aligned box, and the IoU of the two axis-aligned boxes is returned. With ``symmetric`` the
    prediction is also rotated about its own y axis by ``2*pi*k/20`` (k = 0..19) and the largest IoU is
    kept (NaN values are ignored, as by the evaluators' running max that starts at 0).

    Pass metric RTs for the IoU and :func:`normalize_rt` of both RTs for the NIoU (sizes unchanged).
    (The image-plane IoU of 2D boxes that the detector's suppression uses is
    :func:`lightproto.solvers.suppress.box_iou_2d`.)

    Args:
        pred_RT: (4, 4) or (N, 4, 4) float64, prediction, object -> camera.
        pred_size: (3,) or (N, 3) canonical extents of the prediction.
        gt_RT: (4, 4) or (N, 4, 4) float64, ground truth.
        gt_size: (3,) or (N, 3) canonical extents of the ground truth.
        symmetric: bool or (N,) bool, whether to sweep the prediction about y (bottle, bowl, can, and a
            mug whose gt handle is hidden).

    Returns:
        float or (N,) float64 in [0, 1]. Boxes that cannot overlap give 0 (two overlapping boxes of zero
        volume give NaN, 0/0).

    Note:
        This is not an oriented-box IoU: a box with equal x and z extents rotated by 90 degrees about y
        has IoU 1, and the IoU is lenient to rotation errors in general (METRICS.md Q9).

    Example:
        Two unit cubes, the second shifted by half its width along x: overlap 1/2, union 3/2.

        >>> RT_1 = np.eye(4); RT_2 = np.eye(4); RT_2[0, 3] = 0.5
        >>> round(box_iou(RT_1, [1, 1, 1], RT_2, [1, 1, 1]), 12)
        0.333333333333
    """
    p, single_p = _as_rts(pred_RT, "pred_RT")
    g, single_g = _as_rts(gt_RT, "gt_RT")
    n = _pair_count(p, g, "pred_RT", "gt_RT")
    p, g = np.broadcast_to(p, (n, 4, 4)), np.broadcast_to(g, (n, 4, 4))
    ps, gs = _as_sizes(pred_size, "pred_size", n), _as_sizes(gt_size, "gt_size", n)
    sym = as_flags(symmetric, "symmetric", n)
    return _out(_box_iou(p, ps, g, gs, sym), single_p and single_g)


# --------------------------------------------------------------------------------------------- rotation
def _rotation_cosines(pred_RT: F64, gt_RT: F64) -> tuple[F64, F64, F64]:
    """Cosines of the three rotation-error modes (none, y, flip) for (N, 4, 4) pairs, unclipped."""
    r1 = pred_RT[:, :3, :3] / np.cbrt(np.linalg.det(pred_RT[:, :3, :3]))[:, None, None]
    r2 = gt_RT[:, :3, :3] / np.cbrt(np.linalg.det(gt_RT[:, :3, :3]))[:, None, None]
    cos_full = (np.einsum("nij,nij->n", r1, r2) - 1) / 2
    y1, y2 = r1[:, :, 1], r2[:, :, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_y = np.einsum("ni,ni->n", y1, y2) / (np.linalg.norm(y1, axis=1) * np.linalg.norm(y2, axis=1))
    cos_flip = (np.einsum("nij,j,nij->n", r1, _FLIP, r2) - 1) / 2
    return cos_full, cos_y, cos_flip


def _official_rotation_error_deg(RT_1: F64, RT_2: F64, mode: int) -> float:
    """The rotation error of one pair with the evaluators' own sequence of numpy operations.

    Used only where the vectorised cosine lies within 1e-9 of +-1, so that the NaN pattern of quirk Q6 /
    L1 (which decides numbers for bit-identical rotations) comes out as in the official code.
    """
    R1 = RT_1[:3, :3] / np.cbrt(np.linalg.det(RT_1[:3, :3]))
    R2 = RT_2[:3, :3] / np.cbrt(np.linalg.det(RT_2[:3, :3]))
    with np.errstate(invalid="ignore"):
        if mode == 1:
            y = np.array([0, 1, 0])
            y1 = R1 @ y
            y2 = R2 @ y
            theta = np.arccos(y1.dot(y2) / (np.linalg.norm(y1) * np.linalg.norm(y2)))
        elif mode == 2:
            R = R1 @ R2.transpose()
            R_rot = R1 @ np.diag(_FLIP) @ R2.transpose()
            theta = min(np.arccos((np.trace(R) - 1) / 2), np.arccos((np.trace(R_rot) - 1) / 2))
        else:
            R = R1 @ R2.transpose()
            theta = np.arccos((np.trace(R) - 1) / 2)
    return float(theta * (180 / np.pi))


def _rotation_error_deg(pred_RT: F64, gt_RT: F64, mode: NDArray[np.int_], clip: bool = False) -> F64:
    """Unchecked :func:`rotation_error_deg` on (N, 4, 4) pairs with integer modes (0 none, 1 y, 2 flip)."""
    cos_full, cos_y, cos_flip = _rotation_cosines(pred_RT, gt_RT)
    if clip:
        cos_full, cos_y, cos_flip = (np.clip(c, -1.0, 1.0) for c in (cos_full, cos_y, cos_flip))
    with np.errstate(invalid="ignore"):
        th_full, th_y, th_flip = np.arccos(cos_full), np.arccos(cos_y), np.arccos(cos_flip)
    # Python's min(a, b) keeps a unless b < a: a NaN first argument stays NaN.
    th_flip = np.where(th_flip < th_full, th_flip, th_full)
    theta = np.choose(mode, [th_full, th_y, th_flip]) * (180 / np.pi)
    if not clip:
        cos_sel = np.choose(mode, [cos_full, cos_y, cos_full])
        near = ~(np.abs(cos_sel) < 1 - 1e-9) | ((mode == 2) & ~(np.abs(cos_flip) < 1 - 1e-9))
        for k in np.flatnonzero(near):
            theta[k] = _official_rotation_error_deg(pred_RT[k], gt_RT[k], int(mode[k]))
    return theta


def _mode_codes(symmetry: str | Sequence[str], n: int) -> NDArray[np.int_]:
    names = [symmetry] * n if isinstance(symmetry, str) else list(symmetry)
    if len(names) != n:
        raise InputError(f"symmetry must be one mode or {n} modes, got {len(names)}")
    bad = [s for s in names if s not in ROTATION_SYMMETRY_MODES]
    if bad:
        raise InputError(f"symmetry must be one of {ROTATION_SYMMETRY_MODES}, got {bad[0]!r}")
    return np.array([ROTATION_SYMMETRY_MODES.index(s) for s in names], dtype=np.int64)


def rotation_error_deg(
    pred_RT: ArrayLike, gt_RT: ArrayLike, symmetry: str | Sequence[str] = "none", clip: bool = False
) -> float | F64:
    """Rotation error in degrees between two RTs, as the NOCS-lineage evaluators compute it.

    With ``R = RT[:3, :3] / cbrt(det(RT[:3, :3]))`` for both RTs:

    * ``"none"``: ``arccos((trace(R_pred R_gt^T) - 1) / 2)``;
    * ``"y"``: the angle between the y axes, ``arccos(y_pred . y_gt / (|y_pred| |y_gt|))`` (bottle, bowl,
      can, and a mug whose gt handle is hidden);
    * ``"flip"``: the smaller of the full error and the error after a 180 degree flip about y (the
      evaluators' rule for phone, eggbox and glue).

    Args:
        pred_RT: (4, 4) or (N, 4, 4) float64.
        gt_RT: (4, 4) or (N, 4, 4) float64.
        symmetry: one of ``"none"``, ``"y"``, ``"flip"``, or one per pair.
        clip: clip the cosine to [-1, 1]. The evaluators do not (the default), so that rounding gives NaN
            for about 20% of bit-identical rotations (quirk Q6 / L1); with ``clip=True`` they give 0.

    Returns:
        float or (N,) float64, degrees in [0, 180], or NaN where the unclipped cosine leaves [-1, 1].

    Example:
        >>> RT = np.eye(4); RT[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # 90 deg about y
        >>> round(rotation_error_deg(RT, np.eye(4)), 9), round(rotation_error_deg(RT, np.eye(4), "y"), 9)
        (90.0, 0.0)
    """
    p, single_p = _as_rts(pred_RT, "pred_RT")
    g, single_g = _as_rts(gt_RT, "gt_RT")
    n = _pair_count(p, g, "pred_RT", "gt_RT")
    p, g = np.broadcast_to(p, (n, 4, 4)), np.broadcast_to(g, (n, 4, 4))
    return _out(_rotation_error_deg(p, g, _mode_codes(symmetry, n), clip=bool(clip)), single_p and single_g)


# --------------------------------------------------------------------------------------------- translation
def _shift_error(pred_RT: F64, gt_RT: F64) -> F64:
    d = pred_RT[:, :3, 3] - gt_RT[:, :3, 3]
    return np.sqrt(np.einsum("ni,ni->n", d, d)) * 100


def shift_error(pred_RT: ArrayLike, gt_RT: ArrayLike) -> float | F64:
    """Translation error ``100 * ||t_pred - t_gt||``.

    On metric RTs (t in metres) this is centimetres. On :func:`normalize_rt` RTs it is a percentage of
    the object scale d: ``100 * ||t_pred / s_pred - t_gt / s_gt||``, so "0.2d" means a value below 20.

    Args:
        pred_RT: (4, 4) or (N, 4, 4) float64.
        gt_RT: (4, 4) or (N, 4, 4) float64.

    Returns:
        float or (N,) float64.

    Example:
        >>> pred, gt = np.eye(4), np.eye(4)
        >>> pred[:3, 3], gt[:3, 3] = [0.03, 0.04, 1.0], [0.0, 0.0, 1.0]
        >>> round(shift_error(pred, gt), 9)
        5.0
    """
    p, single_p = _as_rts(pred_RT, "pred_RT")
    g, single_g = _as_rts(gt_RT, "gt_RT")
    n = _pair_count(p, g, "pred_RT", "gt_RT")
    return _out(_shift_error(np.broadcast_to(p, (n, 4, 4)), np.broadcast_to(g, (n, 4, 4))), single_p and single_g)


# --------------------------------------------------------------------------------------------- AP
def _average_precision(flags: NDArray[np.bool_], num_gt: int) -> F64:
    """VOC all-point AP of ranked TP flags, one column per threshold: (n, T) bool -> (T,) float64.

    Recall is float32 (``float32(tp) / n_gt``), precision float64, as in the evaluators.
    """
    n, T = flags.shape
    if n == 0:
        return np.zeros(T)
    tp = np.cumsum(flags, axis=0)
    prec = tp / np.arange(1, n + 1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        rec = tp.astype(np.float32) / np.float32(num_gt)
    prec = np.concatenate([np.zeros((1, T)), prec, np.zeros((1, T))])
    rec = np.concatenate([np.zeros((1, T)), rec.astype(np.float64), np.ones((1, T))])
    prec = np.maximum.accumulate(prec[::-1], axis=0)[::-1]
    step = rec[1:] - rec[:-1]
    changed = rec[1:] != rec[:-1]
    return np.sum(np.where(changed, step * prec[1:], 0.0), axis=0)


def average_precision(tp_flags: ArrayLike, num_gt: int) -> float | F64:
    """VOC all-point-interpolated average precision of a ranked list of TP/FP flags.

    ``prec_k = tp_k / k`` and ``rec_k = tp_k / num_gt`` (float32, as in the evaluators); precision is made
    non-increasing from the right and summed over the recall steps. The list is used in the given order:
    sort by score first where the protocol ranks by score.

    Args:
        tp_flags: (n,) or (n, T) bool, the ranked flags (one column per threshold).
        num_gt: the number of ground-truth objects (>= 0).

    Returns:
        float, or (T,) float64 for 2-D flags. ``n = 0`` gives 0; ``num_gt = 0`` with ``n > 0`` gives NaN.

    Example:
        TP, FP, TP with 2 gts: the second TP comes at precision 2/3.

        >>> round(average_precision([True, False, True], 2), 6)
        0.833333
    """
    a = np.asarray(tp_flags)
    if a.dtype != np.bool_ or a.ndim not in (1, 2):
        raise InputError(f"tp_flags must be an (n,) or (n, T) bool array, got {describe(tp_flags)}")
    if isinstance(num_gt, bool) or not isinstance(num_gt, (int, np.integer)) or num_gt < 0:
        raise InputError(f"num_gt must be an integer >= 0, got {num_gt!r}")
    ap = _average_precision(a[:, None] if a.ndim == 1 else a, int(num_gt))
    return float(ap[0]) if a.ndim == 1 else ap
