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

from ..solvers.suppress import box_iou_2d as box_iou
from ..solvers.suppress import suppress_overlapping_boxes_2d as suppress_across_categories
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
