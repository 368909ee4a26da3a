"""Suppression of duplicate detections: one home for both of lightproto's greedy tests.

Two stages of the detector remove duplicates, each with its own test:

* within a category, after the 9D refinement: two 6D models of one instance can converge
  to one pose; :func:`suppress_duplicate_translations` keeps the better-supported pose of
  each group of nearby centres (3D, in the unit of the object points);
* across categories, on the image: an object whose pixels matched two categories gives
  one detection in each; :func:`suppress_overlapping_boxes_2d` keeps the better-scoring
  one by the image-plane IoU of their projected boxes (:func:`box_iou_2d`).

Both are greedy, best first, and numpy only. The 3D IoU of the NOCS metrics is another
quantity: :func:`lightproto.metrics.box_iou`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError
from ..types import F64
from ..validation import as_boxes, check_range

__all__ = ["box_iou_2d", "suppress_overlapping_boxes_2d", "suppress_duplicate_translations"]


def box_iou_2d(a: ArrayLike, b: ArrayLike) -> F64:
    """Pairwise IoU of axis-aligned image boxes.

    Args:
        a: (N, 4) float64 ``[x0, y0, x1, y1]`` with ``x0 <= x1``, ``y0 <= y1``, pixels.
        b: (M, 4) float64, the same.

    Returns:
        (N, M) float64 intersection over union in [0, 1]; 0 where both areas are 0.

    Raises:
        InputError: for another shape, non-finite values or inverted boxes.

    Example:
        >>> box_iou_2d(np.array([[0., 0., 2., 2.]]), np.array([[1., 0., 3., 2.], [5., 5., 6., 6.]]))
        array([[0.33333333, 0.        ]])
    """
    a = as_boxes(a, "a")
    b = as_boxes(b, "b")
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=-1)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=-1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def suppress_overlapping_boxes_2d(boxes: ArrayLike, category_ids: Sequence[int], max_iou: float) -> list[int]:
    """Greedy suppression of image boxes that overlap a better one of another category.

    Within a category the extraction and :func:`suppress_duplicate_translations` already
    keep one pose per instance; an object whose pixels matched two categories gives one
    detection in each. This keeps, in the given order (best first), each box whose IoU
    with every kept box of a different category is below ``max_iou``.

    Being 2D, it also drops a real object of another category hidden behind a
    better-scoring one of similar image size; a depth test cannot tell those cases apart
    without metric scales (two categories' mean scales put one object at two depths).

    Args:
        boxes: (N, 4) float64 image boxes ``[u0, v0, u1, v1]``, best detection first.
        category_ids: (N,) their categories.
        max_iou: IoU in (0, 1] from which the worse detection is dropped.

    Returns:
        Indices of the kept detections, in the given order.

    Raises:
        InputError: for boxes that are not (N, 4), or N category ids that do not match.

    Example:
        >>> b = np.array([[0., 0., 10., 10.], [1., 1., 10., 10.], [1., 1., 10., 10.], [20., 0., 30., 9.]])
        >>> suppress_overlapping_boxes_2d(b, [0, 0, 1, 2], 0.5)
        [0, 1, 3]
    """
    boxes = as_boxes(boxes, "boxes")
    cats = np.asarray(category_ids).reshape(-1)
    if len(cats) != len(boxes):
        raise InputError(f"category_ids must have {len(boxes)} entries like boxes, got {len(cats)}")
    check_range("max_iou", max_iou, 0.0, 1.0, low_open=True)
    iou = box_iou_2d(boxes, boxes)
    kept: list[int] = []
    for i in range(len(boxes)):
        if all(cats[j] == cats[i] or iou[i, j] < max_iou for j in kept):
            kept.append(i)
    return kept


def suppress_duplicate_translations(
    translations: ArrayLike, scores: ArrayLike, min_distance: float = 0.2
) -> list[int]:
    """Greedy centre-distance suppression of poses, for use after the 9D refinement.

    Two 6D models of one instance can pass the extraction's duplicate tests when one of
    them is badly off (a wrong face) and then converge to the same pose in
    :func:`~lightproto.solvers.refine_9d`. This keeps the poses in order of decreasing
    score and drops each whose centre lies within ``min_distance`` of a kept one (the
    extraction's ``dup_distance``).

    Args:
        translations: (M, 3) float64 pose centres, unit of the object points.
        scores: (M,) support of each pose (e.g. its number of inliers).
        min_distance: least distance between kept centres, >= 0.

    Returns:
        Indices of the kept poses, highest score first (ties: the earlier pose first).

    Raises:
        InputError: for a score count that differs from the pose count, or a negative
            ``min_distance``.

    Example:
        >>> suppress_duplicate_translations([[0., 0., 2.], [0.05, 0., 2.], [1., 0., 2.]], [100, 300, 50])
        [1, 2]
    """
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    sc = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(sc) != len(t):
        raise InputError(f"scores must have {len(t)} entries like translations, got {len(sc)}")
    check_range("min_distance", min_distance, 0.0, None)
    kept: list[int] = []
    for i in np.argsort(-sc, kind="stable"):
        if all(np.linalg.norm(t[i] - t[j]) >= min_distance for j in kept):
            kept.append(int(i))
    return kept
