"""Real-photo evidence for 3D detections, from a 2D detector trained on real photos.

The 3D models learn what objects look like from renders. MediaPipe's SSD-MobileNetV2
(:mod:`lightproto.features.ssd`) learned 23 classes from Open Images photos, four of them ours
(Bottle, Camera, Laptop; Mug and Coffee cup for ``mug``). For each 3D detection this module
reads what the SSD says about the detection's 2D box (the bounds of its projected 3D box),
as three numbers in [0, 1], the inputs that :mod:`lightproto.calibration` weighs:

``own``
    the SSD's best probability for the detection's own category over the anchors whose box
    overlaps the detection's by IoU >= ``min_iou``; 0 for a category the SSD does not know
    (``bowl``, ``can``: :data:`SSD_CLASSES`);
``other``
    the same for the SSD classes of our *other* categories (a ``bowl`` box that the SSD calls
    a Coffee cup);
``foreign``
    the same for the SSD classes that are none of ours (Person, Cat, Car, Table, ...): a
    box the SSD explains as something else.

:func:`ssd_detections` decodes the SSD's own detections of our categories, as MediaPipe does,
for the detector's two-stage mode (:attr:`lightproto.detector.DetectorOptions.box_detector`).

This module is numpy only; the SSD itself runs in the detector (it needs torch).

Example:
    >>> boxes = np.array([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 60.0, 60.0]])
    >>> probs = np.zeros((2, len(OIDV4_LABELS)), np.float32)
    >>> probs[0, OIDV4_LABELS.index("Coffee cup")] = 0.6
    >>> probs[1, OIDV4_LABELS.index("Person")] = 0.9
    >>> box_evidence(np.array([[1.0, 0.0, 10.0, 11.0]]), boxes, probs, ["mug"]).round(2).tolist()
    [[0.6, 0.0, 0.0]]
    >>> box_evidence(np.array([[1.0, 0.0, 10.0, 11.0]]), boxes, probs, ["bowl"]).round(2).tolist()
    [[0.0, 0.6, 0.0]]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .solvers.suppress import box_iou_2d
from .validation import check_range

__all__ = [
    "EVIDENCE_NAMES",
    "OIDV4_LABELS",
    "SSD_CLASSES",
    "SSD_MIN_SCORE",
    "SSD_NMS_IOU",
    "Boxes2DDetections",
    "box_evidence",
    "ssd_detections",
]

#: The SSD's classes, index 0 the background (the same tuple as ``lightproto.features.ssd``'s,
#: kept here so that this module needs no torch).
OIDV4_LABELS: tuple[str, ...] = (
    "background", "Bicycle", "Boot", "Laptop", "Person", "Chair", "Cattle", "Desk", "Cat", "Computer mouse",
    "Computer monitor", "Box", "Mug", "Coffee cup", "Stationary bicycle", "Table", "Bottle", "High heels",
    "Vehicle", "Footwear", "Dog", "Book", "Camera", "Car",
)  # fmt: skip
#: The SSD classes that are each of our categories (none for bowl and can).
SSD_CLASSES: Mapping[str, tuple[str, ...]] = {
    "bottle": ("Bottle",),
    "bowl": (),
    "camera": ("Camera",),
    "can": (),
    "laptop": ("Laptop",),
    "mug": ("Mug", "Coffee cup"),
}
#: MediaPipe Objectron's default ``min_detection_confidence``, which its Python API passes to
#: this SSD's ``TensorsToDetectionsCalculator.min_score_thresh``: the score from which its 2D
#: detections count (the peer's own operating point, not fitted to anything here).
SSD_MIN_SCORE = 0.5
#: The IoU of MediaPipe's non-maximum suppression of the SSD's boxes
#: (``NonMaxSuppressionCalculator.min_suppression_threshold`` in its Objectron graphs).
SSD_NMS_IOU = 0.4
#: Names of the columns of :func:`box_evidence`.
EVIDENCE_NAMES: tuple[str, str, str] = ("own", "other", "foreign")


def _columns(names: Sequence[str]) -> np.ndarray:
    return np.array([OIDV4_LABELS.index(n) for n in names], dtype=np.int64)


def box_evidence(
    detection_boxes: np.ndarray,
    ssd_boxes: np.ndarray,
    ssd_probabilities: np.ndarray,
    categories: Sequence[str],
    min_iou: float = 0.5,
) -> np.ndarray:
    """What the SSD says about each detection's 2D box (module docstring).

    Args:
        detection_boxes: (M, 4) ``(x0, y0, x1, y1)`` pixels: the bounds of each detection's
            projected 3D box.
        ssd_boxes: (A, 4) the SSD's decoded anchor boxes, same pixels.
        ssd_probabilities: (A, 24) the SSD's class probabilities (:data:`OIDV4_LABELS`).
        categories: M category names; a name not in :data:`SSD_CLASSES` gets ``own`` 0 and
            counts every category's SSD classes as ``other``.
        min_iou: least IoU of an anchor box with a detection's box for its say to count.

    Returns:
        (M, 3) float64 in [0, 1]: ``own``, ``other``, ``foreign`` (:data:`EVIDENCE_NAMES`).

    Raises:
        InputError: on shapes that do not fit.
    """
    det = np.asarray(detection_boxes, dtype=np.float64).reshape(-1, 4)
    boxes = np.asarray(ssd_boxes, dtype=np.float64)
    probs = np.asarray(ssd_probabilities, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4 or probs.shape != (len(boxes), len(OIDV4_LABELS)):
        raise InputError(f"ssd_boxes must be (A, 4) and ssd_probabilities (A, {len(OIDV4_LABELS)}), "
                         f"got {boxes.shape} and {probs.shape}")
    if len(categories) != len(det):
        raise InputError(f"categories must have one entry per detection box ({len(det)}), got {len(categories)}")
    check_range("min_iou", min_iou, 0.0, 1.0, low_open=True)
    out = np.zeros((len(det), 3))
    if len(det) == 0 or len(boxes) == 0:
        return out
    near = box_iou_2d(det, boxes) >= min_iou  # (M, A)
    ours = sorted({n for names in SSD_CLASSES.values() for n in names})
    foreign = _columns([n for n in OIDV4_LABELS[1:] if n not in ours])
    own_other = {c: (_columns(SSD_CLASSES.get(c, ())), _columns([n for n in ours if n not in SSD_CLASSES.get(c, ())]))
                 for c in set(categories)}
    for i, c in enumerate(categories):
        if not near[i].any():
            continue
        p = probs[near[i]]
        own, other = own_other[c]
        out[i] = (p[:, own].max() if len(own) else 0.0, p[:, other].max(), p[:, foreign].max())
    return out


@dataclass(frozen=True, eq=False)
class Boxes2DDetections:
    """2D detections of our categories: boxes, category names and scores, best first.

    Attributes:
        boxes: (M, 4) float64 ``(u0, v0, u1, v1)`` pixels.
        categories: M category names (ours: ``"mug"``, ...).
        scores: (M,) float64 in [0, 1].
    """

    boxes: np.ndarray
    categories: tuple[str, ...]
    scores: np.ndarray

    def __len__(self) -> int:
        return len(self.categories)


def ssd_detections(
    boxes: np.ndarray,
    probabilities: np.ndarray,
    categories: Sequence[str] | None = None,
    min_score: float = SSD_MIN_SCORE,
    nms_iou: float = SSD_NMS_IOU,
) -> Boxes2DDetections:
    """The SSD's detections of our categories, decoded as MediaPipe decodes them.

    Each anchor takes its best class other than the background, with that class's
    probability as its score (MediaPipe's ``TensorsToDetectionsCalculator``); anchors whose
    class is one of ``categories``' SSD classes (:data:`SSD_CLASSES`) and whose score is at
    least ``min_score`` are kept, and greedy non-maximum suppression over all of them
    (whatever the class) removes a box that overlaps a better one by IoU above ``nms_iou``.
    An anchor whose best class is foreign (a Person holding a cup) is not a cup detection.

    Args:
        boxes: (A, 4) anchor boxes ``(u0, v0, u1, v1)`` (``Boxes2D.boxes``).
        probabilities: (A, 24) class probabilities, columns as :data:`OIDV4_LABELS`.
        categories: our categories to report (None: all that the SSD knows).
        min_score: least score, in [0, 1].
        nms_iou: suppression IoU, in [0, 1].

    Returns:
        :class:`Boxes2DDetections`, best score first.

    Raises:
        InputError: on badly shaped input, an unknown category or an out-of-range threshold.

    Example:
        >>> probs = np.zeros((3, len(OIDV4_LABELS)), np.float32)
        >>> probs[:, OIDV4_LABELS.index("Coffee cup")] = [0.7, 0.6, 0.2]
        >>> boxes = np.array([[0.0, 0, 10, 10], [1.0, 0, 10, 10], [50.0, 50, 60, 60]])
        >>> out = ssd_detections(boxes, probs)
        >>> out.categories, out.scores.round(2).tolist()
        (('mug',), [0.7])
    """
    b = np.asarray(boxes, dtype=np.float64)
    p = np.asarray(probabilities, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 4 or p.shape != (len(b), len(OIDV4_LABELS)):
        raise InputError(
            f"boxes must be (A, 4) and probabilities (A, {len(OIDV4_LABELS)}), got {b.shape} and {p.shape}"
        )
    names = [c for c in SSD_CLASSES if SSD_CLASSES[c]] if categories is None else list(categories)
    unknown = [c for c in names if c not in SSD_CLASSES]
    if unknown:
        raise InputError(f"categories must be among {list(SSD_CLASSES)}, got unknown {unknown}")
    check_range("min_score", min_score, 0.0, 1.0)
    check_range("nms_iou", nms_iou, 0.0, 1.0)
    ours = {OIDV4_LABELS.index(label): name for name in names for label in SSD_CLASSES[name]}
    best = 1 + np.argmax(p[:, 1:], axis=1) if len(p) else np.zeros(0, np.int64)
    score = p[np.arange(len(p)), best]
    keep = np.flatnonzero(np.isin(best, list(ours)) & (score >= min_score))
    keep = keep[np.argsort(-score[keep], kind="stable")]
    iou = box_iou_2d(b[keep], b[keep])
    chosen: list[int] = []
    for i in range(len(keep)):
        if all(iou[i, j] <= nms_iou for j in chosen):
            chosen.append(i)
    rows = keep[chosen]
    return Boxes2DDetections(b[rows], tuple(ours[int(k)] for k in best[rows]), score[rows])
