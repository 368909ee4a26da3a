"""The detector: feature backend -> dense matching -> multi-instance 6D -> 9D -> detections.

One module per job:

* :mod:`~lightproto.detector.options`: :class:`DetectorOptions`, the stages' options nested;
* :mod:`~lightproto.detector.model`: a model file into backend, prototypes and defaults;
* :mod:`~lightproto.detector.scoring`: the score of a detection;
* :mod:`~lightproto.detector.core`: :class:`Detector` and the per-image flow, :func:`detect`.

Suppression (2D across categories, 3D within one) lives in :mod:`lightproto.solvers.suppress`;
its old names here (:func:`box_iou`, :func:`suppress_across_categories`) are kept.

Example:
    >>> from lightproto.detector import Detector, DetectorOptions
    >>> DetectorOptions(min_points=16).solver_options(cell_size=4.0).min_inliers
    16
"""

from __future__ import annotations

from typing import Any

from .core import (
    CELL_CACHE_SIZE,
    Detector,
    ScaleEstimator,
    _image_box,
    as_camera,
    default_detector,
    detect,
    resolve_camera,
)
from .model import DEFAULT_MODEL, MAX_INPUT_SIDE
from .options import FLAT_OPTIONS, MAX_THREADS, SET_BY_DETECTOR, DetectorOptions

__all__ = [
    "DetectorOptions", "Detector", "detect", "default_detector", "resolve_camera", "as_camera", "DEFAULT_MODEL",
    "ScaleEstimator", "box_iou", "suppress_across_categories", "MAX_THREADS", "CELL_CACHE_SIZE", "MAX_INPUT_SIDE",
    "FLAT_OPTIONS", "SET_BY_DETECTOR", "_image_box",
]  # fmt: skip

#: Old names of functions that moved to :mod:`lightproto.solvers.suppress`, resolved on first
#: use: the solvers import scipy, which ``import lightproto`` does not load.
_MOVED_TO_SUPPRESS = {"box_iou": "box_iou_2d", "suppress_across_categories": "suppress_overlapping_boxes_2d"}


def __getattr__(name: str) -> Any:
    if name in _MOVED_TO_SUPPRESS:
        from ..solvers import suppress

        return getattr(suppress, _MOVED_TO_SUPPRESS[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
