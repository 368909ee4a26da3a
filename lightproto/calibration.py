"""Calibrated detection scores: the probability that a detection is right.

A detector's raw score (``coverage * similarity``, :mod:`lightproto.detector`) orders the
detections of one image well enough for average precision, but its value means nothing: on
real photos without any target object the shipped model gave raw scores up to 0.82, higher
than on a real cup (issue 11). :class:`ScoreCalibration` maps the raw evidence of a detection
to an estimate of

    P(right) = P(category right and NIoU >= 0.25 with a ground-truth object of that category),

by logistic regression (Platt scaling, with a few more inputs than the score) fitted on
validation images that include object-free photos. ``DetectorOptions.min_score`` then has a
meaning: 0.5 drops every detection that is more probably wrong than right.

Inputs of the map, per detection (:func:`calibration_features`):
    ``logit(raw score)``, ``log(inliers)`` and a per-category offset (categories differ: a bowl
    and a mug are matched with different reliability). The fit is L2-regularised, so a
    category with few validation detections keeps an offset near the common one.

The fit needs scikit-learn; applying a calibration needs numpy only (one dot product and a
sigmoid), so loading a calibrated model costs no import.

Example:
    >>> cal = ScoreCalibration(("mug", "bowl"), weights=(1.0, 0.5), category_offsets=(0.2, -0.2),
    ...                        intercept=-2.0)
    >>> round(cal.probability(0.5, 100, "mug"), 4)
    0.6231
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError, ModelError
from .validation import check_range

__all__ = [
    "ScoreCalibration",
    "calibration_features",
    "fit_score_calibration",
    "label_detections",
    "reliability_table",
    "expected_calibration_error",
    "NIOU_RIGHT",
]

#: A detection is "right" when its category is right and its NIoU with a ground-truth object
#: of that category is at least this (the paper's NIoU25).
NIOU_RIGHT = 0.25

#: Raw scores are clipped to [_EPS, 1 - _EPS] before the logit, so 0 and 1 stay finite.
_EPS = 1e-4

#: Version of the stored dict; :meth:`ScoreCalibration.from_dict` refuses others.
_FORMAT = 1


def calibration_features(raw_scores: Any, num_inliers: Any) -> np.ndarray:
    """The category-independent inputs of the calibration map.

    Args:
        raw_scores: (N,) raw detection scores in [0, 1].
        num_inliers: (N,) inlier counts, >= 1.

    Returns:
        (N, 2) float64: ``logit(clip(score))`` and ``log(inliers)``.
    """
    s = np.clip(np.asarray(raw_scores, dtype=np.float64).reshape(-1), _EPS, 1.0 - _EPS)
    n = np.maximum(np.asarray(num_inliers, dtype=np.float64).reshape(-1), 1.0)
    if s.shape != n.shape:
        raise InputError(f"num_inliers must have one entry per score ({s.size}), got {n.size}")
    return np.stack([np.log(s) - np.log1p(-s), np.log(n)], axis=1)


@dataclass(frozen=True)
class ScoreCalibration:
    """A fitted map from a detection's raw evidence to P(right) (see the module docstring).

    Attributes:
        categories: category names, in the order of ``category_offsets``.
        weights: (2,) weights of ``logit(raw score)`` and ``log(inliers)``.
        category_offsets: one additive offset per category (0 for a category not fitted).
        intercept: the common offset.
        min_score: the threshold chosen with it (written into the model's inference
            options by ``lightproto calibrate``); 0.5 drops what is more probably wrong.
        meta: provenance (data, images, detections, positives, Brier score, ECE), free-form.
    """

    categories: tuple[str, ...]
    weights: tuple[float, float]
    category_offsets: tuple[float, ...]
    intercept: float
    min_score: float = 0.5
    meta: Mapping[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "categories", tuple(str(c) for c in self.categories))
        object.__setattr__(self, "weights", tuple(float(w) for w in self.weights))
        object.__setattr__(self, "category_offsets", tuple(float(o) for o in self.category_offsets))
        object.__setattr__(self, "intercept", float(self.intercept))
        object.__setattr__(self, "meta", dict(self.meta or {}))
        if len(self.weights) != 2:
            raise InputError(f"weights must have 2 entries (logit score, log inliers), got {len(self.weights)}")
        if len(self.category_offsets) != len(self.categories):
            raise InputError(f"category_offsets must have one entry per category ({len(self.categories)}), "
                             f"got {len(self.category_offsets)}")
        values = (*self.weights, *self.category_offsets, self.intercept)
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"calibration parameters must be finite, got {values}")
        check_range("min_score", self.min_score, 0.0, 1.0)

    def probabilities(self, raw_scores: Any, num_inliers: Any, categories: Sequence[str]) -> np.ndarray:
        """P(right) of N detections.

        Args:
            raw_scores: (N,) raw scores in [0, 1].
            num_inliers: (N,) inlier counts.
            categories: N category names; a name the calibration does not know gets offset 0.

        Returns:
            (N,) float64 in (0, 1).
        """
        x = calibration_features(raw_scores, num_inliers)
        if len(categories) != len(x):
            raise InputError(f"categories must have one entry per score ({len(x)}), got {len(categories)}")
        index = {c: i for i, c in enumerate(self.categories)}
        offsets = np.array([self.category_offsets[index[c]] if c in index else 0.0 for c in categories])
        z = x @ np.asarray(self.weights) + offsets + self.intercept
        return 1.0 / (1.0 + np.exp(-z))

    def probability(self, raw_score: float, num_inliers: int, category: str) -> float:
        """P(right) of one detection (see :meth:`probabilities`)."""
        return float(self.probabilities([raw_score], [num_inliers], [category])[0])

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (stored in the model file's ``meta["score_calibration"]``)."""
        return {
            "format": _FORMAT,
            "categories": list(self.categories),
            "weights": list(self.weights),
            "category_offsets": list(self.category_offsets),
            "intercept": self.intercept,
            "min_score": float(self.min_score),
            "meta": dict(self.meta or {}),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ScoreCalibration:
        """Inverse of :meth:`to_dict`; a malformed dict raises :class:`~lightproto.errors.ModelError`."""
        if not isinstance(d, Mapping) or d.get("format") != _FORMAT:
            raise ModelError(f"score_calibration must be a dict of format {_FORMAT}, got {d!r:.200}")
        try:
            return cls(
                categories=tuple(d["categories"]),
                weights=tuple(d["weights"]),  # type: ignore[arg-type]
                category_offsets=tuple(d["category_offsets"]),
                intercept=d["intercept"],
                min_score=d.get("min_score", 0.5),
                meta=dict(d.get("meta") or {}),
            )
        except (KeyError, TypeError, ValueError, InputError) as e:
            raise ModelError(f"score_calibration is malformed: {e}") from e


def label_detections(record: Mapping[str, Any], categories: Sequence[str], niou: float = NIOU_RIGHT) -> np.ndarray:
    """Whether each detection of one result record is right (category and NIoU >= ``niou``).

    Detections are taken best score first; each claims the unclaimed ground-truth object of
    its category with the largest NIoU, as average precision counts a true positive, so a
    duplicate of a found object is wrong. NIoU is :func:`lightproto.metrics.box_iou` of the
    scale-normalised poses, with the y sweep for bottle, bowl, can and a mug whose handle is
    hidden (the evaluators' rule).

    Args:
        record: a result record (``gt_*`` and ``pred_*`` keys, 1-based class ids), e.g. from
            :func:`lightproto.evaluation.predict_records`.
        categories: the names of the 1-based class ids.
        niou: the NIoU a right detection reaches.

    Returns:
        (N,) bool, in the order of ``record["pred_scores"]``.
    """
    from .metrics import box_iou, normalize_rt
    from .metrics._common import ROTATION_Y_SYMMETRIC

    check_range("niou", niou, 0.0, 1.0, low_open=True)
    pred_ids = np.asarray(record["pred_class_ids"], dtype=np.int64).reshape(-1)
    n = len(pred_ids)
    right = np.zeros(n, dtype=bool)
    gt_ids = np.asarray(record["gt_class_ids"], dtype=np.int64).reshape(-1)
    if n == 0 or len(gt_ids) == 0:
        return right
    pred_rt = normalize_rt(np.asarray(record["pred_RTs"], dtype=np.float64).reshape(n, 4, 4))
    gt_rt = normalize_rt(np.asarray(record["gt_RTs"], dtype=np.float64).reshape(-1, 4, 4))
    pred_size = np.asarray(record["pred_scales"], dtype=np.float64).reshape(n, 3)
    gt_size = np.asarray(record["gt_scales"], dtype=np.float64).reshape(-1, 3)
    handle = np.asarray(record.get("gt_handle_visibility", np.ones(len(gt_ids))), dtype=np.int64).reshape(-1)
    claimed = np.zeros(len(gt_ids), dtype=bool)
    for i in np.argsort(-np.asarray(record["pred_scores"], dtype=np.float64), kind="stable"):
        same = np.flatnonzero((gt_ids == pred_ids[i]) & ~claimed)
        if len(same) == 0:
            continue
        name = categories[pred_ids[i] - 1]
        sym = (name in ROTATION_Y_SYMMETRIC) | ((name == "mug") & (handle[same] == 0))
        ious = np.nan_to_num(np.asarray(box_iou(
            np.repeat(pred_rt[i:i + 1], len(same), 0), np.repeat(pred_size[i:i + 1], len(same), 0),
            gt_rt[same], gt_size[same], np.broadcast_to(sym, len(same)),
        ), dtype=np.float64).reshape(-1))
        best = int(np.argmax(ious))
        if ious[best] >= niou:
            right[i] = True
            claimed[same[best]] = True
    return right


def fit_score_calibration(
    raw_scores: Any,
    num_inliers: Any,
    categories: Sequence[str],
    right: Any,
    category_names: Sequence[str],
    regularization: float = 1.0,
    min_score: float = 0.5,
    meta: Mapping[str, Any] | None = None,
) -> ScoreCalibration:
    """Fit P(right) by L2-regularised logistic regression (scikit-learn's ``lbfgs``).

    Args:
        raw_scores: (N,) raw scores of validation detections.
        num_inliers: (N,) their inlier counts.
        categories: N category names.
        right: (N,) bool, whether each is right (:func:`label_detections`).
        category_names: the model's categories (each gets an offset, 0 where none was seen).
        regularization: inverse L2 strength ``C`` (scikit-learn's convention).
        min_score: stored with the calibration.
        meta: provenance stored with it.

    Returns:
        The fitted :class:`ScoreCalibration`.

    Raises:
        InputError: with fewer than 2 right or 2 wrong detections (nothing to separate).
    """
    from sklearn.linear_model import LogisticRegression

    x = calibration_features(raw_scores, num_inliers)
    y = np.asarray(right, dtype=bool).reshape(-1)
    if len(y) != len(x) or len(categories) != len(x):
        raise InputError(f"right and categories must have one entry per score ({len(x)}), "
                         f"got {len(y)} and {len(categories)}")
    if y.sum() < 2 or (~y).sum() < 2:
        raise InputError(f"calibration needs at least 2 right and 2 wrong detections, got {int(y.sum())} right "
                         f"and {int((~y).sum())} wrong")
    check_range("regularization", regularization, 0.0, None, low_open=True)
    names = tuple(category_names)
    onehot = np.zeros((len(x), len(names)))
    for j, c in enumerate(categories):
        if c in names:
            onehot[j, names.index(c)] = 1.0
    model = LogisticRegression(C=regularization, max_iter=1000)
    model.fit(np.hstack([x, onehot]), y)
    coef = model.coef_.reshape(-1)
    return ScoreCalibration(
        categories=names,
        weights=(float(coef[0]), float(coef[1])),
        category_offsets=tuple(float(v) for v in coef[2:]),
        intercept=float(model.intercept_[0]),
        min_score=min_score,
        meta=meta,
    )


def reliability_table(probabilities: Any, right: Any, bins: int = 10) -> list[dict[str, float]]:
    """Rows of a reliability diagram: per probability bin, mean prediction and observed rate.

    Args:
        probabilities: (N,) predicted P(right) in [0, 1].
        right: (N,) bool outcomes.
        bins: equal-width bins on [0, 1].

    Returns:
        One dict per non-empty bin: ``low``, ``high``, ``count``, ``mean_probability``,
        ``observed`` (fraction right). The expected calibration error is
        ``sum(count * |observed - mean_probability|) / N``.

    Example:
        >>> rows = reliability_table([0.1, 0.15, 0.9, 0.95], [False, False, True, False], bins=2)
        >>> [(r["count"], r["observed"]) for r in rows]
        [(2.0, 0.0), (2.0, 0.5)]
    """
    p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
    y = np.asarray(right, dtype=bool).reshape(-1)
    if p.shape != y.shape:
        raise InputError(f"right must have one entry per probability ({p.size}), got {y.size}")
    check_range("bins", bins, 1, 1000, integer=True)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, bins - 1)
    rows = []
    for b in range(bins):
        sel = which == b
        if sel.any():
            rows.append({"low": float(edges[b]), "high": float(edges[b + 1]), "count": float(sel.sum()),
                         "mean_probability": float(p[sel].mean()), "observed": float(y[sel].mean())})
    return rows


def expected_calibration_error(probabilities: Any, right: Any, bins: int = 10) -> float:
    """Expected calibration error: the count-weighted mean |observed - predicted| over bins.

    The bins are those of :func:`reliability_table`; 0 for a perfectly calibrated score.
    """
    rows = reliability_table(probabilities, right, bins)
    n = sum(r["count"] for r in rows)
    return float(sum(r["count"] * abs(r["observed"] - r["mean_probability"]) for r in rows) / max(n, 1.0))
